"""The command line's output: one-line errors, stdout and files that may not be written (full, closed, a
device), each failure an :class:`OutputError` with its one-line reason."""

from __future__ import annotations

import os
import stat
import sys
import tempfile


def fail(message: str, code: int = 2) -> int:
    print(f'error: {message}', file=sys.stderr)
    return code


class OutputError(Exception):
    """Output that could not be written (stdout or a file), with the one-line reason."""


def say(text: str) -> None:
    """``text`` and a newline on stdout, flushed; OutputError if stdout cannot take it (full, closed pipe)."""
    try:
        sys.stdout.write(text + '\n')
        sys.stdout.flush()
    except OSError as exc:
        raise OutputError(f'cannot write to stdout: {exc.strerror or exc}') from None


def write_output(option: str, path: str, write) -> None:
    """``write(path)`` (draws a figure or writes a file there); OutputError naming ``option`` if it fails."""
    try:
        write(path)
    except (OSError, ValueError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
        raise OutputError(f'{option} {path}: cannot write it: {reason}') from None


def km_h(x: float) -> str:
    """A speed for an error line, compactly (1e+300, not 300 digits)."""
    return f'{x:.4g}'


def check_output_file(path: str, option: str) -> str | None:
    """None if ``path`` looks writable, else a one-line reason; checked before anything is computed.

    Its folder must exist and take a new file (a file is created there and removed: ``os.access`` says yes to
    root in /proc); an existing target must be a regular file that opens for writing, or a pipe. A device is
    refused: /dev/full takes nothing, /dev/null keeps nothing, a terminal is no place for a PNG. A write that
    fails later (a disk that fills up) is still caught when it is written.
    """
    folder = os.path.dirname(os.path.abspath(path))
    example = {'--json': 'study.json', '--trace-csv': 'drive.csv'}.get(option, 'plan.png')
    if not os.path.isdir(folder):
        return f'{option} {path}: folder {folder} does not exist'
    if os.path.isdir(path):
        return f'{option} {path} is a folder; give a file name such as {example}'
    if not os.access(folder, os.W_OK):
        return f'{option} {path}: folder {folder} is not writable'
    try:
        tempfile.TemporaryFile(dir=folder).close()
    except OSError as exc:
        return f'{option} {path}: folder {folder} takes no new file: {exc.strerror or exc}'
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return None
    except OSError as exc:
        return f'{option} {path}: {exc.strerror or exc}'
    if stat.S_ISFIFO(mode):
        return None
    if not stat.S_ISREG(mode):
        return f'{option} {path} is not a regular file (a device?); give a file name such as {example}'
    try:
        os.close(os.open(path, os.O_WRONLY | os.O_APPEND))      # opened, not truncated, nothing written
    except OSError as exc:
        return f'{option} {path}: cannot be written: {exc.strerror or exc}'
    return None


def silence_stdout() -> None:
    """Point the process's stdout at /dev/null, so that Python's last flush at exit finds somewhere to put what
    is left (else it adds 'Exception ignored ... BrokenPipeError' to the one line). Not when a caller has
    replaced sys.stdout (tests capturing it): that is theirs."""
    if sys.stdout is not sys.__stdout__:
        return
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass        # no file descriptor behind sys.stdout (embedded): nothing is flushed at exit
