"""CI check of the README's main job: `fitting demo --out DIR` wrote its files and every number in
them is finite. Usage: python .ci/check_demo.py DIR (exit status 1 with one line per problem)."""
import csv
import json
import math
import pathlib
import sys

REQUIRED = {  # file -> paths of values that must be present (and finite)
    "calibration.json": [("parameters", "log_delta_ref", "value"), ("parameters", "Q_b", "value"),
                         ("parameters", "log_delta_ref", "se_total"), ("parameters", "Q_b", "se_total")],
    "prediction_porous.json": [("rms_density_error", "all"), ("rms_with_delta_ref_doubled", "all")],
}
CSV_COLUMNS = ("time_s", "measured_relative_density", "predicted_relative_density")


def numbers(obj, where=""):
    """(path, value) of every number in a JSON document; None (null) is not a number."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from numbers(v, f"{where}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from numbers(v, f"{where}[{i}]")
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        yield where, float(obj)


def main(folder) -> int:
    out, problems = pathlib.Path(folder), []
    for name, paths in REQUIRED.items():
        f = out / name
        if not f.is_file():
            problems.append(f"{f}: missing")
            continue
        doc = json.loads(f.read_text())
        problems += [f"{f}: {p} = {v}" for p, v in numbers(doc) if not math.isfinite(v)]
        for path in paths:
            v = doc
            for key in path:
                v = v.get(key) if isinstance(v, dict) else None
            if not isinstance(v, (int, float)):
                problems.append(f"{f}: {'.'.join(path)} missing")
    f = out / "prediction_porous.csv"
    rows = list(csv.DictReader(f.open())) if f.is_file() else []
    if not rows:
        problems.append(f"{f}: missing or empty")
    for k, row in enumerate(rows):
        for c in CSV_COLUMNS:
            try:
                ok = math.isfinite(float(row[c]))
            except (KeyError, TypeError, ValueError):
                ok = False
            if not ok:
                problems.append(f"{f}: row {k + 1} column {c} = {row.get(c)!r}")
    png = out / "demo.png"
    if not (png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"):
        problems.append(f"{png}: missing or not a PNG")
    print("\n".join(problems) if problems else f"{out}: demo outputs present and finite")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
