"""The report writes the paper-format markdown table, keeps a CSV row per pair/method/run, and draws a PNG."""
from __future__ import annotations

import csv
import json
from pathlib import Path

from fflogo_core.bench.report import markdown_table, summaries, write_report
from fflogo_core.bench.runner import FIELDS, Row


def _write_csv(path: Path) -> None:
    rows = [
        Row("p0", "a", 0, 0, True, True, 2.0, 0.1, 1.0, 0.0, 10, 10, timings=json.dumps({"features": 0.5})),
        Row("p1", "a", 0, 1, True, False, 50.0, 2.0, 3.0, 0.0, 10, 10, timings=json.dumps({"features": 0.7})),
        Row("p0", "b", 0, 0, False, False, float("nan"), float("nan"), 0.2, 0.0, 10, 10, error="RuntimeError: boom"),
        Row("p1", "b", 0, 1, True, True, 4.0, 0.2, 0.4, 0.0, 10, 10, meta=json.dumps({"overlap": "0.8"})),
    ]
    for r in rows:
        r.meta = json.dumps({"overlap": "0.8" if r.pair == "p1" else "0.2", "family": "rooms" if r.pair == "p1" else "halls"})
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(r.as_csv() for r in rows)


def test_report_writes_table_csv_png(tmp_path: Path) -> None:
    csv_path = tmp_path / "results.csv"
    _write_csv(csv_path)
    md, png, sums = write_report(csv_path, tmp_path, order=["b", "a"], labels={"a": "Method A"})
    text = md.read_text()
    assert "| Method | Recall % | TE (m) | RE (deg) | median s/pair |" in text
    assert "| Method A `a` | 50.00 | 0.100 | 2.00 | 2.000 | - | 2 | 0 |" in text
    assert "| `b` | 50.00 | 0.200 | 4.00 | 0.300 | - | 2 | 1 |" in text
    assert text.index("`b`") < text.index("Method A")  # requested order
    assert "features" in text and "RuntimeError: boom" in text
    assert "| `a` | 100.0 | - | - | 0.0 |" in text  # recall by overlap bin: p0 (0.2) recalled, p1 (0.8) not
    assert "| Method | halls (n=1) | rooms (n=1) |" in text  # recall by scene family: p0 halls, p1 rooms
    assert "| `a` | 100.0 | 0.0 |" in text and "| `b` | 0.0 | 100.0 |" in text
    assert png.stat().st_size > 1000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with csv_path.open() as fh:
        assert len(list(csv.DictReader(fh))) == 4
    assert [s.method for s in sums] == ["b", "a"]


def test_markdown_table_dashes_for_no_recall() -> None:
    rows = [{"pair": "p", "method": "x", "re_deg": "90", "te_m": "3", "time_s": "1", "ok": "True"}]
    assert "| `x` | 0.00 | - | - | 1.000 | - | 1 | 0 |" in markdown_table(summaries(rows))
