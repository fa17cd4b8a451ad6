"""Two-column numeric CSV files (a header, then one pair of numbers per line): grade files, speed traces and
speed-limit files read through :func:`read_pairs`, with one error message per kind of fault, each naming the file
and the line. Imports nothing of the package.
"""

from __future__ import annotations

import csv
import math


def read_pairs(path: str, header: tuple[str, str], what: str) -> tuple[list[tuple[int, float, float]], int]:
    """(the (line number, first, second) of each data line of ``path`` after its header ``header``, the number
    of its last line read: for a message about the file as a whole).

    Blank lines and lines starting with ``#`` are skipped. Raises ``ValueError`` naming ``path`` and the line where
    the file cannot be read (``what``: what it holds, for the message), the first line is not ``header``, a line
    has other than two values, or a value is not a finite number. The caller checks the values' own ranges.
    """
    try:
        with open(path, encoding='utf-8', newline='') as stream:
            rows = [(n, row) for n, row in enumerate(csv.reader(stream), start=1)
                    if row and any(c.strip() for c in row) and not row[0].lstrip().startswith('#')]
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f'{path}: cannot read the {what}: {exc}') from None
    except csv.Error as exc:
        raise ValueError(f'{path}: not a valid CSV file: {exc}') from None
    if not rows or tuple(c.strip() for c in rows[0][1]) != tuple(header):
        found = ','.join(rows[0][1]) if rows else '(empty file)'
        raise ValueError(f'{path}: line {rows[0][0] if rows else 1}: the first line must be the header '
                         f'{",".join(header)}, got {found!r}')
    out = []
    for n, row in rows[1:]:
        if len(row) != 2:
            raise ValueError(f'{path}: line {n}: expected 2 values ({", ".join(header)}), got {len(row)}')
        try:
            a, b = float(row[0]), float(row[1])
        except ValueError:
            raise ValueError(f'{path}: line {n}: not a number: {",".join(row)!r}') from None
        if not (math.isfinite(a) and math.isfinite(b)):
            raise ValueError(f'{path}: line {n}: not a finite number: {",".join(row)!r}')
        out.append((n, a, b))
    return out, rows[-1][0]
