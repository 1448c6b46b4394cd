#!/usr/bin/env bash
# Reproduces the shipped detectors (gatenav/perception/weights/): datasets, the paper's two-step
# training (synthetic pretraining, lab fine-tuning), float ONNX export, int8 quantization, Table II.
# Budgets are sized for a 2-core CPU (see the model cards); on a GPU raise them (the recipe's caps
# of 100 / 20 epochs and patience 10 / 5 then apply).  Usage: scripts/train_models.sh [DATA] [RUNS]
# Integrity: every file is built in $RUNS/ship with a .sha256 sidecar (verified by the next step that
# reads it), copied into the weights folder without the sidecars, and SHA256SUMS there is rewritten
# (scripts/model_cards.py) before anything loads the new shipped files: gatenav refuses a shipped file
# that SHA256SUMS does not list with its checksum.
set -euo pipefail
DATA=${1:-data}; RUNS=${2:-data/runs}; W=gatenav/perception/weights
PRE_S=${PRE_S:-1100}; FT_S=${FT_S:-1100}; MIX_S=${MIX_S:-1700}; FC_PRE_S=${FC_PRE_S:-360}; FC_FT_S=${FC_FT_S:-360}
CR_S=${CR_S:-660}; PRE_EP=${PRE_EP:-10}; FT_EP=${FT_EP:-20}; MIX_EP=${MIX_EP:-8}; FC_PRE_EP=${FC_PRE_EP:-2}
FC_FT_EP=${FC_FT_EP:-4}; CR_EP=${CR_EP:-8}; FT2_EP=${FT2_EP:-6}
gen() { [ -f "$DATA/$2/manifest.json" ] && grep -q '"complete": true' "$DATA/$2/manifest.json" ||
        gatenav dataset generate --domain "$1" --n "$3" --out "$DATA/$2" --seed "$4" --workers 2 -q --read-noise gaussian; }  # (the draw of the shipped sets)
gen lab lab_train 12000 11; gen lab lab_val 1000 12; gen lab lab_test 2000 13
gen unseen unseen_test 2000 14; gen synthetic synth 24000 10; gen lab lab_train2 12000 15
# lab views 3 to 5.5 m from the target gate, near its axis: the drone just past one gate looking at the
# other through or beside it, the view after the mission's turn (the default spawns stop at 4 m)
[ -f "$DATA/lab_far/manifest.json" ] || gatenav dataset generate --domain lab --n 4000 --out "$DATA/lab_far" \
    --seed 16 --pose-source random --distance 3,5.5 --bearing 25 --back-view 0 -q --read-noise gaussian
S="$RUNS/ship"; mkdir -p "$W" "$S"
ship() {  # ship MODEL RUN: weights only (no optimizer), float ONNX, int8 ONNX calibrated on lab images
  python -c "import sys; from gatenav.perception.model_files import load_torch, save_torch; ck=load_torch(sys.argv[1]); save_torch({'model':ck['model'],'meta':ck.get('meta',{})},sys.argv[2])" "$2/best.pt" "$S/$1.pt"
  if [ "$1" != dummy ]; then
    gatenav export "$1" --weights "$S/$1.pt" --out "$S/$1.onnx"
    gatenav quantize "$1" --weights "$S/$1.onnx" --calib "$DATA/lab_train" --out "$S/${1}_int8.onnx"
  fi
  for f in "$S/$1.pt" "$S/$1.onnx" "$S/${1}_int8.onnx"; do if [ -f "$f" ]; then cp "$f" "$W/"; fi; done
  python scripts/model_cards.py --checksums >/dev/null  # SHA256SUMS (and the cards' Files lines) for the new files
}
# Frontnet ("the CNN"): pretrain on synthetic (val = last 5 %), fine-tune on lab (cosine lr)
gatenav train frontnet --train "$DATA/synth" --out "$RUNS/frontnet_pre" --epochs "$PRE_EP" --patience 10 \
    --lr-schedule cosine --time-budget "$PRE_S"
gatenav train frontnet --train "$DATA/lab_train" --val "$DATA/lab_val" --init "$RUNS/frontnet_pre/best.pt" \
    --out "$RUNS/frontnet_ft3" --epochs "$FT_EP" --patience 5 --lr-schedule cosine --time-budget "$FT_S"
# an experiment, off by default (FAR=1): a second fine-tuning step with the far views. Tried before the
# nearest-gate labelling (docs/datasets.md), on the then lab-only fine-tune: it did not stop the crashes
# from +45 deg and scored worse on lab_val (2.37 px vs 1.78)
[ "${FAR:-0}" = 1 ] && gatenav train frontnet --train "$DATA/lab_train" "$DATA/lab_far" --val "$DATA/lab_val" \
    --init "$RUNS/frontnet_ft3/best.pt" --out "$RUNS/frontnet_ft2" --epochs "$FT2_EP" --patience 5 --lr 3e-4 \
    --lr-schedule cosine --time-budget "$FT_S"
ship frontnet "$RUNS/frontnet_ft3"  # the shipped frontnet since 2026-12-22: then scripts/train_frontnet_negatives.sh
# an experiment, off by default (MIX=1): a third step on lab + synthetic together at half the lr, to keep
# what the synthetic rooms taught about unseen looks. Tried before the nearest-gate labelling; stopped after
# 3 of 8 epochs (~11 min) it scored lab_test 2.92 px / unseen 16.3 px against the lab-only 2.00 / 23.2
if [ "${MIX:-0}" = 1 ]; then
  gatenav train frontnet --train "$DATA/lab_train" "$DATA/lab_train2" "$DATA/synth" --val "$DATA/lab_val" \
      --init "$RUNS/frontnet_ft3/best.pt" --out "$RUNS/frontnet_mix" --epochs "$MIX_EP" --patience 5 --lr 5e-4 \
      --lr-schedule cosine --time-budget "$MIX_S"
fi
# FCNN: same two steps, heatmap MSE; the original Crupi FCNN and the dummy on lab data only
gatenav train fcnn --train "$DATA/synth" --out "$RUNS/fcnn_pre" --epochs "$FC_PRE_EP" --lr-schedule cosine \
    --time-budget "$FC_PRE_S"
gatenav train fcnn --train "$DATA/lab_train" --val "$DATA/lab_val" --init "$RUNS/fcnn_pre/best.pt" \
    --out "$RUNS/fcnn_ft3" --epochs "$FC_FT_EP" --patience 5 --lr-schedule cosine --time-budget "$FC_FT_S"
ship fcnn "$RUNS/fcnn_ft3"
gatenav train crupi --train "$DATA/lab_train" --val "$DATA/lab_val" --out "$RUNS/crupi3" --epochs "$CR_EP" \
    --patience 5 --lr-schedule cosine --time-budget "$CR_S"
ship crupi "$RUNS/crupi3"
gatenav train dummy --train "$DATA/lab_train" --val "$DATA/lab_val" --out "$RUNS/dummy3"
ship dummy "$RUNS/dummy3"
gatenav eval --lab-test "$DATA/lab_test" --unseen "$DATA/unseen_test" --json "$RUNS/table2.json" | tee "$RUNS/table2.md"
python scripts/model_cards.py --runs "$RUNS" --table "$RUNS/table2.json"  # the cards and SHA256SUMS
