"""Write gatenav/perception/weights/NAME.md, the model cards, and SHA256SUMS, the shipped weights' checksums.

    python scripts/model_cards.py --runs data/runs --table data/runs/table2.json
    python scripts/model_cards.py --checksums     # after replacing weight files: SHA256SUMS + the cards' Files lines

Reads each run's ``history.json`` (config, epochs, why it stopped, validation
RMSE) and ``table2.json`` (``gatenav eval``), plus the weight files' sizes and
SHA-256, so a card never says more than the files behind it. Sections of a card
whose heading says "added by hand" are kept when it is rewritten.

``SHA256SUMS`` (coreutils' ``sha256sum`` format: ``sha256sum -c SHA256SUMS`` in
that folder checks it) lists every ``*.pt`` / ``*.onnx`` there; gatenav verifies
each shipped file against it before parsing it (``gatenav/perception/model_files.py``),
and tests/test_faults_integrity.py fails when it does not match the files.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout: the package's own checksum routines

from gatenav.perception.model_files import MANIFEST_NAME, sha256_file, write_sums  # noqa: E402

W = ROOT / "gatenav" / "perception" / "weights"
WEIGHT_SUFFIXES = (".pt", ".onnx")
HAND_SECTION = re.compile(r"^## .*added by hand", re.M)
MANIFEST_NOTE = (f"`{MANIFEST_NAME}` in this folder lists the same checksums; gatenav verifies a file against it "
                 "before loading it and refuses one that does not match.")
RUNS = {  # model: (pretraining run or None, fine-tuning / only run)
    "frontnet": ("frontnet_pre", "frontnet_ft3"),
    "fcnn": ("fcnn_pre", "fcnn_ft3"),
    "crupi": (None, "crupi3"),
    "dummy": (None, "dummy3"),
}
TITLE = {"frontnet": "Frontnet (\"the CNN\")", "fcnn": "FCNN (ours, paper's figures)",
         "crupi": "Crupi et al.'s original FCNN (baseline)", "dummy": "Dummy (mean training label)"}


def _run_lines(runs: Path, run: str) -> list[str]:
    h = json.loads((runs / run / "history.json").read_text())
    c, hist = h["config"], h["history"]
    best = min(hist, key=lambda r: r["val_loss"])
    lines = [f"- `{run}`: `gatenav train {c['model']} --train {' '.join(c['train'])}"
             + (f" --val {' '.join(c['val'])}" if c["val"] else "")
             + (f" --init {c['init']}" if c.get("init") else "")
             + f" --epochs {c['epochs']} --patience {c['patience']} --lr {c['lr']}"
             + (f" --lr-schedule {c['lr_schedule']}" if c.get("lr_schedule", "constant") != "constant" else "")
             + (f" --time-budget {c['time_budget_s']:.0f}" if c.get("time_budget_s") else "")
             + f" --seed {c['seed']}`"]
    if c["model"] != "dummy":
        lines.append(f"  {len(hist)} epochs ({h.get('stopped', '?')}), {hist[-1]['time_s'] / 60:.1f} min on "
                     f"the 2-core CPU at ~{hist[-1].get('images_per_s', 0):.0f} img/s; best epoch {best['epoch']}: "
                     f"validation RMSE {best['val_rmse_px']:.2f} px")
    else:
        lines.append(f"  validation RMSE {best['val_rmse_px']:.2f} px (the label spread)")
    return lines


def weight_files(name: str | None = None) -> list[Path]:
    """The shipped weight files (of model ``name``: ``NAME.pt``, ``NAME.onnx``, ``NAME_int8.onnx``)."""
    files = sorted(p for p in W.iterdir() if p.suffix in WEIGHT_SUFFIXES)
    return files if name is None else [p for p in files if p.stem in (name, f"{name}_int8")]


def write_manifest() -> Path:
    """W/SHA256SUMS for every shipped weight file."""
    return write_sums(W / MANIFEST_NAME, {f.name: sha256_file(f) for f in weight_files()})


def calibration(path: Path) -> str:
    """How an int8 file was calibrated, from its metadata (``gatenav quantize`` writes it)."""
    import onnx

    from gatenav.perception.model_files import read_metadata

    meta = read_metadata(onnx.load(str(path), load_external_data=False))
    n = meta.get("calibration_images", "256")
    if meta.get("calibration_augment", "none") == "flight":
        return f"{n} calibration images: {int(n) // 2} lab and the same through the flight augmentation"
    return f"{n} lab calibration images"


def file_lines(name: str) -> list[str]:
    out = []
    for f in weight_files(name):
        kind = {".pt": "float32 torch state dict (weights only)"}.get(f.suffix, "")
        if f.suffix == ".onnx":
            kind = f"int8 ONNX (QDQ, per-tensor, BN folded, {calibration(f)})" if "int8" in f.name \
                else "float32 ONNX (BN folded)"
        out.append(f"- `{f.name}`: {kind}, {f.stat().st_size / 1024:.0f} KiB, SHA-256 `{sha256_file(f)}`")
    return out


def with_files(text: str, name: str) -> str:
    """``text`` (a card) with its "## Files" list regenerated (sizes and checksums of the files now)."""
    lines = text.splitlines()
    start = lines.index("## Files") + 2
    end = start
    while end < len(lines) and lines[end].startswith("- `"):
        end += 1
    note = [] if MANIFEST_NOTE in text else ["", MANIFEST_NOTE]
    return "\n".join(lines[:start] + file_lines(name) + note + lines[end:]) + ("\n" if text.endswith("\n") else "")


def hand_sections(path: Path) -> str:
    """What the card at ``path`` holds from its first "added by hand" section on ("" if none)."""
    text = path.read_text() if path.exists() else ""
    m = HAND_SECTION.search(text)
    return text[m.start():] if m else ""


def _with_ci(m: dict) -> str:
    """"RMSE [lo, hi]" of a ``gatenav eval`` metrics dict (a table written before the intervals: the RMSE)."""
    lo, hi = m.get("errors", {}).get("all", {}).get("rmse_ci95") or (None, None)
    return f"{m['rmse_px']:.2f}" + (f" [{lo:.2f}, {hi:.2f}]" if lo is not None else "")


def card(name: str, runs: Path, table: dict) -> str:
    row = table["models"][name]
    cnt = row["counts"]
    out = [f"# Model card: {TITLE[name]}", "",
           f"Written {dt.date.today().isoformat()} by `scripts/model_cards.py` from the runs of "
           "`scripts/train_models.sh` (seed 0 everywhere; datasets regenerate bit-for-bit from their seeds).", "",
           "## Files", ""]
    out += file_lines(name)
    out += ["", MANIFEST_NOTE, "", "## Architecture", "",
            f"{cnt['params']:,} parameters ({row['counts']['params_with_aux']:,} with our visibility / gate-present "
            f"head where there is one), {cnt['macs'] / 1e6:.2f} MMAC, {cnt['memory_mib']:.2f} MiB (counted as the "
            "paper's Table II; docs/models.md)", "", "## Data and training", ""]
    for r in RUNS[name]:
        if r and (runs / r / "history.json").exists():
            out += _run_lines(runs, r)
    out += ["", "Datasets (`gatenav dataset generate`, see `scripts/train_models.sh` for the seeds): "
            "synthetic 24,000 (pretraining, last 5 % validation), lab_train 12,000, lab_val 1,000, "
            "lab_test 2,000, unseen_test 2,000.", "", "## Metrics (`gatenav eval`)", "",
            "RMSE in pixels over the visible corners (160x160 input), with its 95 % bootstrap interval over "
            "images where the table has one.", "",
            "| split | float32 | int8 | mean error float32 | visibility acc. | gate-present acc. |",
            "| --- | --- | --- | --- | --- | --- |"]
    for split, res in row["results"].items():
        f = res["float"]
        if f.get("errors", {}).get("all", {}).get("n_corners") == 0:  # a no-gate split: no corner, no RMSE
            continue
        i8 = res.get("int8", {}).get("rmse_px")
        out.append(f"| {split} | {_with_ci(f)} | {'-' if i8 is None else _with_ci(res['int8'])} | "
                   f"{f['mean_error_px']:.2f} | {f['visibility_accuracy']:.3f} | {f['gate_present_accuracy']:.3f} |")
    p = row.get("paper") or {}
    out += ["", f"Paper (real lab images): float {p.get('float')} px, int8 {p.get('int8')} px.", ""]
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default="data/runs")
    ap.add_argument("--table", default="data/runs/table2.json")
    ap.add_argument("--checksums", action="store_true",
                    help="only rewrite SHA256SUMS and the cards' Files lines (no runs or table needed)")
    args = ap.parse_args()
    print(f"written {write_manifest()}")
    if args.checksums:
        for md in sorted(W.glob("*.md")):
            md.write_text(with_files(md.read_text(), md.stem))
            print(f"updated the Files of {md}")
        return 0
    table = json.loads(Path(args.table).read_text())
    for name in table["models"]:
        path = W / f"{name}.md"
        hand = hand_sections(path)
        path.write_text(card(name, Path(args.runs), table) + ("\n" + hand if hand else ""))
        print(f"written {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
