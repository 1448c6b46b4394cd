"""The flight log's CSV rows: the fast formatter writes what csv.writer writes for the same fields, and its
floats read back to 9 significant digits."""

from __future__ import annotations

import csv
import io
import math
import random

import numpy as np

from gatenav.mission.runner.flightlog import FLOAT_FORMAT, RowFormatter


def _csv_line(fields) -> str:
    buf = io.StringIO(newline="")
    csv.writer(buf).writerow(fields)
    return buf.getvalue()


def _random_value(r: random.Random):
    k = r.randrange(12)
    if k < 5:
        return r.choice([r.uniform(-5, 5), r.uniform(-1e6, 1e6), 10 ** r.uniform(-30, 30), 0.1 * r.randrange(10000)])
    if k == 5:
        return r.choice([math.nan, math.inf, -math.inf, -0.0, 0.0, 5e-324, 1.7976931348623157e308])
    if k == 6:
        return r.choice([np.float64(r.uniform(-3, 3)), np.float32(r.uniform(-3, 3)), np.float64(math.nan)])
    if k == 7:
        return r.choice([r.randrange(-10**6, 10**6), np.int64(r.randrange(100)), True, False])
    if k == 8:
        return None
    return r.choice(["navigate", "", "VelocitySetpoint", "a,b", 'say "hi"', "line\nbreak", "cr\r", " spaced ",
                     "%s %d", "naïve"])


def test_fast_rows_are_the_csv_writers_rows_with_formatted_floats():
    fmt = RowFormatter()
    r = random.Random(7)
    for _ in range(3000):
        n = r.randrange(1, 8)
        row = tuple(_random_value(r) for _ in range(n))
        expected = _csv_line([FLOAT_FORMAT % v if isinstance(v, (float, np.floating)) else v for v in row])
        assert fmt.line(row) == expected, row
        assert fmt.line(list(row)) == expected, row  # a list is a row too
    # the same row signature again after a quoted string: the fast path still checks every string
    sig = (1.0, "plain", 2)
    assert fmt.line(sig) == "1,plain,2\r\n"
    assert fmt.line((1.0, "a,b", 2)) == '1,"a,b",2\r\n'
    assert fmt.line((1.0, "", 2)) == "1,,2\r\n"
    assert fmt.line(("",)) == '""\r\n'  # csv.writer quotes a row's only field when it is empty


def test_floats_read_back_to_nine_significant_digits():
    fmt = RowFormatter()
    r = random.Random(3)
    values = [r.uniform(-10, 10) * 10 ** r.randrange(-8, 8) for _ in range(2000)]
    rows = list(csv.reader(io.StringIO("".join(fmt.line((v, "x")) for v in values), newline="")))
    for v, (text, s) in zip(values, rows):
        assert s == "x"
        back = float(text)
        assert abs(back - v) <= 5e-9 * abs(v), (v, text)
        digits = text.lstrip("-").split("e")[0].replace(".", "").lstrip("0")
        assert len(digits) <= 9, text
    # a clock at 100 Hz reads as its ticks, not as float noise (repr gave 0.30000000000000004)
    assert fmt.line((0.1 + 0.2, 123.45 + 1e-13)) == "0.3,123.45\r\n"
    assert [float(x) for x in fmt.line((math.nan, math.inf, -math.inf)).strip().split(",")][1:] == [math.inf, -math.inf]
