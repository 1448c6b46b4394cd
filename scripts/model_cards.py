"""Write gatenav/perception/weights/NAME.md, the model cards, from the training runs and Table II.

    python scripts/model_cards.py --runs data/runs --table data/runs/table2.json

Reads each run's ``history.json`` (config, epochs, why it stopped, validation
RMSE) and ``table2.json`` (``gatenav eval``), plus the weight files' sizes, so
a card never says more than the files behind it.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
from pathlib import Path

W = Path(__file__).resolve().parents[1] / "gatenav" / "perception" / "weights"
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


def card(name: str, runs: Path, table: dict) -> str:
    row = table["models"][name]
    cnt = row["counts"]
    files = sorted(p for p in W.glob(f"{name}*") if p.suffix in (".pt", ".onnx"))
    out = [f"# Model card: {TITLE[name]}", "",
           f"Written {dt.date.today().isoformat()} by `scripts/model_cards.py` from the runs of "
           "`scripts/train_models.sh` (seed 0 everywhere; datasets regenerate bit-for-bit from their seeds).", "",
           "## Files", ""]
    for f in files:
        kind = {".pt": "float32 torch state dict (weights only)"}.get(f.suffix, "")
        if f.suffix == ".onnx":
            kind = "int8 ONNX (QDQ, per-tensor, BN folded, 256 lab calibration images)" if "int8" in f.name \
                else "float32 ONNX (BN folded)"
        out.append(f"- `{f.name}`: {kind}, {f.stat().st_size / 1024:.0f} KiB")
    out += ["", "## Architecture", "",
            f"{cnt['params']:,} parameters ({row['counts']['params_with_aux']:,} with our visibility / gate-present "
            f"head where there is one), {cnt['macs'] / 1e6:.2f} MMAC, {cnt['memory_mib']:.2f} MiB (counted as the "
            "paper's Table II; docs/models.md)", "", "## Data and training", ""]
    for r in RUNS[name]:
        if r and (runs / r / "history.json").exists():
            out += _run_lines(runs, r)
    out += ["", "Datasets (`gatenav dataset generate`, see `scripts/train_models.sh` for the seeds): "
            "synthetic 24,000 (pretraining, last 5 % validation), lab_train 12,000, lab_val 1,000, "
            "lab_test 2,000, unseen_test 2,000.", "", "## Metrics (`gatenav eval`)", "",
            "RMSE in pixels over the visible corners (160x160 input).", "",
            "| split | float32 | int8 | mean error float32 | visibility acc. | gate-present acc. |",
            "| --- | --- | --- | --- | --- | --- |"]
    for split, res in row["results"].items():
        f = res["float"]
        i8 = res.get("int8", {}).get("rmse_px")
        out.append(f"| {split} | {f['rmse_px']:.2f} | {'-' if i8 is None else f'{i8:.2f}'} | "
                   f"{f['mean_error_px']:.2f} | {f['visibility_accuracy']:.3f} | {f['gate_present_accuracy']:.3f} |")
    p = row.get("paper") or {}
    out += ["", f"Paper (real lab images): float {p.get('float')} px, int8 {p.get('int8')} px.", ""]
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default="data/runs")
    ap.add_argument("--table", default="data/runs/table2.json")
    args = ap.parse_args()
    table = json.loads(Path(args.table).read_text())
    for name in table["models"]:
        (W / f"{name}.md").write_text(card(name, Path(args.runs), table))
        print(f"written {W / (name + '.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
