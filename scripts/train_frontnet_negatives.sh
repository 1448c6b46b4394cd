#!/usr/bin/env bash
# Frontnet that knows when there is no gate (issue 13): fine-tunes the shipped CNN on data with no-gate and
# bars-only views (10 % of training views each), lab and synthetic rooms in the same batches, with the flight
# augmentation (motion blur from the drone's own motion, exposure drift, sensor noise, the Himax column
# pattern); the heads' thresholds are picked on the validation split; then float ONNX, int8, and the
# evaluation on fresh seeds (never used in training) with intervals, gate-free rates and robustness.
# Everything is resumable: rerun the same command after an interruption. It starts from the Frontnet of
# scripts/train_models.sh (INIT, default its frontnet_ft3 run: the weights shipped on 2026-12-15); the
# shipped frontnet of 2026-12-22 is this script's PROFILE=cpu run (its model card has the figures).
# Then the visibility / gate-present head is refit on the frozen backbone (`gatenav heads --self-hidden-visible`,
# HEAD=pooled|spatial, default pooled) with 8,000 more synthetic 0-visible views, self-hidden corners taught as
# visible: the shipped head since 2026-12-24 (docs/models.md, "Issue 13: self-hidden corners"); HEADS=0 skips it.
# LAB_TAIL=1 adds a measured alternative, not shipped: 4 more epochs on the lab data alone at lr 1e-4
# (lab 2.55 px against 2.65 and fewer phantom corners, but unseen 14.1 px against 13.5; no flights yet).
# SYN=synthetic_wide INIT=<shipped frontnet.pt> EP=4 LR=3e-4: measured, not shipped (docs/models.md): unseen
# 12.9 px against 13.8 for the same 4 epochs on synthetic, lab unchanged, more bars-only phantom corners.
#   PROFILE=cpu (default): this 2-core machine, ~1 h of training, in the background:
#       nohup scripts/train_frontnet_negatives.sh data runs > runs/negatives.log 2>&1 &
#   PROFILE=gpu: one GPU host with 16 cores: data rendered on its cores, training on the GPU, ~12 min
#       (CUDA is picked by `gatenav train` when present).
# Nothing is copied into the shipped weights folder: ship with SHIP=1 (then `scripts/model_cards.py`).
set -euo pipefail
DATA=${1:-data}; RUNS=${2:-data/runs}; PROFILE=${PROFILE:-cpu}
case "$PROFILE" in
  cpu) W=2; N_LAB=16000; N_SYN=8000; EP=${EP:-20}; BUDGET=${BUDGET:-3300}; BATCH=64 ;;
  gpu) W=16; N_LAB=48000; N_SYN=32000; EP=${EP:-40}; BUDGET=${BUDGET:-480}; BATCH=256 ;;
  *) echo "PROFILE must be cpu or gpu" >&2; exit 2 ;;
esac
MIX=60,4,12,4,20  # 4/3/2/1/0 visible corners; half of the 0-visible views show no gate, half only bars
# --read-noise gaussian: the draw these sets were made with (before 2026-12-24), so they regenerate bit for bit
g() { gatenav dataset generate --workers "$W" -q --read-noise gaussian "$@"; }
g --domain lab --n 1500 --mix $MIX --no-gate 0.5 --seed 32 --out "$DATA/lab_val_neg"
g --domain lab --n "$N_LAB" --mix $MIX --no-gate 0.5 --seed 31 --out "$DATA/lab_neg"
# SYN=synthetic_wide: the widened rooms (light, dark gates, more textures, gate-like clutter; docs/datasets.md)
SYN=${SYN:-synthetic}; SYN_DIR="$DATA/synth_neg"; [ "$SYN" = synthetic ] || SYN_DIR="$DATA/${SYN}_neg"
g --domain "$SYN" --n "$N_SYN" --mix $MIX --no-gate 0.5 --seed 30 --out "$SYN_DIR"
# more 0-visible views of the synthetic rooms (half gate-free, half bars only) for the heads' refit only: they
# halved the unseen hall's false "present" (99 -> 49 %) and its phantom corners (docs/models.md, the heads refit)
[ "${HEADS:-1}" = 1 ] && g --domain "$SYN" --n "$N_SYN" --mix 0,0,0,0,1 --no-gate 0.5 --seed 33 --out "${SYN_DIR%_neg}_zero"
# varied rooms for the gate-present threshold (below): the lab's gate-free frames are separated at any cut
[ "${HEADS:-1}" = 1 ] && g --domain synthetic_wide --n 1500 --mix $MIX --no-gate 0.5 --seed 34 --out "$DATA/synthetic_wide_val"
# fresh test seeds: the paper's mix (Table II), the unseen hall, and sets of 0-visible views only
for s in 41 42 43 44; do g --domain lab --n 1000 --seed $s --out "$DATA/lab_test_$s"; done
for s in 45 46; do g --domain unseen --n 1000 --seed $s --out "$DATA/unseen_test_$s"; done
for s in 47 48; do g --domain lab --n 500 --mix 0,0,0,0,1 --no-gate 0.5 --seed $s --out "$DATA/lab_nogate_$s"; done
g --domain unseen --n 500 --mix 0,0,0,0,1 --no-gate 0.5 --seed 49 --out "$DATA/unseen_nogate_49"
R="$RUNS/frontnet_neg${SYN#synthetic}"; INIT=${INIT:-$RUNS/frontnet_ft3/best.pt}
gatenav train frontnet --train "$DATA/lab_neg" "$SYN_DIR" --val "$DATA/lab_val_neg" \
    --init "$INIT" --out "$R" --epochs "$EP" --patience 8 --lr "${LR:-5e-4}" \
    --lr-schedule cosine --batch-size "$BATCH" --augment flight --time-budget "$BUDGET"
if [ "${LAB_TAIL:-0}" = 1 ]; then
  gatenav train frontnet --train "$DATA/lab_neg" --val "$DATA/lab_val_neg" --init "$R/best.pt" --out "$R-lab" \
      --epochs 4 --patience 4 --lr 1e-4 --lr-schedule cosine --batch-size "$BATCH" --augment flight
  R="$R-lab"
fi
BEST="$R/best.pt"
# the visibility / gate-present head refit on the frozen backbone with more 0-visible views, self-hidden corners
# (corner_state 5) taught as visible (docs/models.md): the corners stay bit for bit, the thresholds are picked
# again on lab_val_neg
if [ "${HEADS:-1}" = 1 ]; then
  gatenav heads frontnet --weights "$BEST" --train "$DATA/lab_neg" "$SYN_DIR" "${SYN_DIR%_neg}_zero" --val "$DATA/lab_val_neg" \
      --head "${HEAD:-pooled}" --augment-passes 1 --self-hidden-visible --out "$R/heads.pt"
  # the gate-present threshold picked again where rooms vary (lab_val_neg + synthetic_wide_val), the visible one
  # kept on lab_val_neg (frontnet.md, "The gate-present threshold picked on varied rooms")
  gatenav thresholds frontnet --weights "$R/heads.pt" --val "$DATA/lab_val_neg" \
      --present-val "$DATA/lab_val_neg" "$DATA/synthetic_wide_val" --self-hidden-visible --out "$R/heads_thr.pt"
  BEST="$R/heads_thr.pt"
fi
S="$R/ship"; mkdir -p "$S"
python -c "import sys; from gatenav.perception.model_files import load_torch, save_torch; ck=load_torch(sys.argv[1]); save_torch({'model':ck['model'],'meta':ck.get('meta',{})},sys.argv[2])" "$BEST" "$S/frontnet.pt"
gatenav export frontnet --weights "$S/frontnet.pt" --out "$S/frontnet.onnx"
# calibrated on clean lab images and the same once more through the flight augmentation: without it the
# int8 network saturates on clipped frames (x1.6 exposure: 4.13 px int8 against 2.62 float; with it 2.62-2.76)
gatenav quantize frontnet --weights "$S/frontnet.onnx" --calib "$DATA/lab_neg" --calib-augment flight \
    --out "$S/frontnet_int8.onnx"
gatenav eval --models frontnet --weights-dir "$S" --lab-test "$DATA"/lab_test_4[1-4] \
    --unseen "$DATA"/unseen_test_4[56] --no-gate "$DATA"/lab_nogate_4[78] --robustness --robustness-limit 1000 \
    --json "$R/eval.json" | tee "$R/eval.md"
# the unseen hall's 0-visible views on their own (the no-gate split pools whatever it is given)
gatenav eval --models frontnet --weights-dir "$S" --lab-test "$DATA/lab_test_41" --no-gate "$DATA/unseen_nogate_49" \
    --json "$R/eval_unseen_no_gate.json" | tee "$R/eval_unseen_no_gate.md"
if [ "${SHIP:-0}" = 1 ]; then
  cp "$S/frontnet.pt" "$S/frontnet.onnx" "$S/frontnet_int8.onnx" gatenav/perception/weights/
  python scripts/model_cards.py --checksums >/dev/null
fi
