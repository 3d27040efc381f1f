"""Stopping a run on SIGINT (Ctrl-C) or SIGTERM without losing or corrupting anything.

Two ways, for two kinds of work:

* :func:`stop_on_signals` (the training commands): the first signal only *requests* a stop
  (:class:`StopRequest`); the training loop polls it at the end of each optimisation step, writes a
  checkpoint of that step (atomically) and raises :class:`TrainingInterrupted`, which carries the
  step, the checkpoint and the signal. ``--resume`` then continues exactly where the run stopped. A
  second signal stops at once (a plain ``KeyboardInterrupt``; the last complete checkpoint stays, and
  a checkpoint being written is dropped, never left half-written).
* :func:`raise_on_signals` (work made of independent atomic pieces, e.g. ``depth precompute``): a
  signal raises :class:`Interrupted` where the program is, so ``finally`` blocks and the atomic
  writers' clean-ups run; complete pieces stay.

Handlers are installed only from the main thread (elsewhere the managers install nothing) and the
previous handlers are restored on exit. A process forked while a handler is installed (a DataLoader
worker) inherits it: there it ignores SIGINT (the main process decides when to stop and shuts its
workers down) and lets any other signal take its previous action, so the workers never save, log or
raise anything themselves. :func:`ignore_stop_signals_in_worker` (the training harness's ``worker_init_fn``, for
workers started any way) ignores SIGTERM too: a signal to the whole process group, as SLURM sends it, must not kill
the workers before the main process has written its checkpoint.

Library code never prints: the CLI catches the exception, prints one line and exits with
:attr:`Interrupted.exit_code` (128 + the signal: 130 for SIGINT, 143 for SIGTERM).
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import FrameType

#: The signals the training commands stop on.
STOP_SIGNALS: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)


def signal_name(signum: int) -> str:
    """``'SIGINT'`` for 2 and so on (``'signal N'`` for a number without a name)."""
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


class Interrupted(KeyboardInterrupt):
    """A run stopped by a signal (a ``KeyboardInterrupt``, so code that lets Ctrl-C through lets it through)."""

    def __init__(self, signum: int, message: str | None = None) -> None:
        self.signum = int(signum)
        super().__init__(message or f"interrupted by {signal_name(signum)}")

    @property
    def exit_code(self) -> int:
        """The shell's convention for a process ended by the signal: 128 + its number."""
        return 128 + self.signum


class TrainingInterrupted(Interrupted):
    """Training stopped on a signal at the end of step :attr:`step`; :attr:`checkpoint` holds that step.

    :attr:`checkpoint` is the ``step_XXXXXXXX.pt`` file (``last.pt`` beside it holds the same); under
    DDP every rank raises this with the same step, and rank 0 has written the file before any rank
    raises.
    """

    def __init__(self, step: int, checkpoint: Path, signum: int) -> None:
        self.step = int(step)
        self.checkpoint = Path(checkpoint)
        super().__init__(signum, f"interrupted by {signal_name(signum)} at step {step}; checkpoint {checkpoint}")


class StopRequest:
    """Set when a stop was asked for; the training loops poll :attr:`signum` between steps.

    :meth:`request` asks for a stop from code (a test, a time limit) as a signal would.
    """

    def __init__(self) -> None:
        self.signum: int | None = None

    @property
    def requested(self) -> bool:
        return self.signum is not None

    def request(self, signum: int = signal.SIGINT) -> None:
        if self.signum is None:
            self.signum = int(signum)


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _install(signals: Sequence[int], handler) -> dict[int, object]:
    previous = {}
    try:
        for s in signals:
            previous[s] = signal.signal(s, handler)
    except BaseException:
        _restore(previous)
        raise
    return previous


def _restore(previous: dict[int, object]) -> None:
    for s, h in previous.items():
        # None: a handler not installed from Python; the default is the best we can give back.
        signal.signal(s, h if h is not None else signal.SIG_DFL)


def _in_forked_child(signum: int, previous: dict[int, object], frame: FrameType | None) -> None:
    """What an inherited handler does in a forked process (see the module docstring)."""
    if signum == signal.SIGINT:
        return
    old = previous.get(signum)
    if callable(old):
        old(signum, frame)
        return
    if old == signal.SIG_IGN:
        return
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)


@contextmanager
def _handling(signals: Sequence[int], on_signal: Callable[[int], None]) -> Iterator[bool]:
    """Within the block, ``on_signal(signum)`` runs on each of ``signals`` in this process (forked children
    inherit the handler and behave as the module docstring says); the previous handlers come back on exit.
    Yields False, installing nothing, outside the main thread (Python allows handlers only there)."""
    if not _in_main_thread():
        yield False
        return
    owner = os.getpid()
    previous: dict[int, object] = {}

    def handler(signum: int, frame: FrameType | None) -> None:
        if os.getpid() != owner:
            _in_forked_child(signum, previous, frame)
            return
        on_signal(signum)

    previous.update(_install(signals, handler))
    try:
        yield True
    finally:
        _restore(previous)


@contextmanager
def stop_on_signals(signals: Sequence[int] = STOP_SIGNALS) -> Iterator[StopRequest]:
    """Within the block, the first of ``signals`` sets the yielded :class:`StopRequest`; a second
    raises ``KeyboardInterrupt`` at once. Outside the main thread nothing is installed (the request
    can still be set with :meth:`StopRequest.request`)."""
    stop = StopRequest()

    def on_signal(signum: int) -> None:
        if stop.requested:
            raise KeyboardInterrupt
        stop.request(signum)

    with _handling(signals, on_signal):
        yield stop


@contextmanager
def raise_on_signals(signals: Sequence[int] = STOP_SIGNALS) -> Iterator[None]:
    """Within the block, each of ``signals`` raises :class:`Interrupted` where the program is (main thread only)."""

    def on_signal(signum: int) -> None:
        raise Interrupted(signum)

    with _handling(signals, on_signal):
        yield


def ignore_stop_signals_in_worker(worker_id: int | None = None) -> None:
    """A training DataLoader's ``worker_init_fn``: the worker ignores SIGINT and SIGTERM.

    A terminal's Ctrl-C, ``kill -- -PGID`` and SLURM's ``scancel`` or time limit signal the whole process group. A
    worker that died of the SIGTERM would make the main process's next batch a ``DataLoader worker ... is killed by
    signal`` error, in the middle of a step and before its checkpoint; ignoring it, the worker lives on while the
    main process finishes the step, writes the checkpoint and shuts the workers down (they also exit by themselves
    once the main process is gone: torch's worker loop watches its parent)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
