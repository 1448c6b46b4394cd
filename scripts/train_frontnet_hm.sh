#!/usr/bin/env bash
# frontnet_hm (issue 13; docs/models.md, "Issue 13: a heatmap-plus-offset head"): 4 epochs from a Frontnet file
# (INIT, default the shipped frontnet.pt: it initialises all but the heatmap head), on the datasets of
# scripts/train_frontnet_negatives.sh (lab_neg, synthetic_wide_neg, lab_val_neg; synthetic_wide_zero for the
# head refit), then the shipped head recipe (`gatenav heads --self-hidden-visible`), float ONNX, int8 with the
# flight calibration, and `gatenav eval` on the card's fresh sets (lab 41-44, unseen 45-46, 0-visible 47-48, 49)
# with robustness. ~11 min of training and ~10 of the rest on the 2-core CPU; resumable (rerun the command).
#   scripts/train_frontnet_hm.sh data runs/hm/b      # DATA holds the sets by those names
# Nothing is copied into the shipped weights folder.
set -euo pipefail
DATA=${1:-data}; R=${2:-runs/frontnet_hm}; N=frontnet_hm
INIT=${INIT:-gatenav/perception/weights/frontnet.pt}; EP=${EP:-4}; LR=${LR:-5e-4}; SEED=${SEED:-1}
gatenav train $N --train "$DATA/lab_neg" "$DATA/synthetic_wide_neg" --val "$DATA/lab_val_neg" --init "$INIT" \
  --out "$R" --epochs "$EP" --patience 8 --lr "$LR" --lr-schedule cosine --batch-size 64 --augment flight \
  --seed "$SEED" --threads 2
gatenav heads $N --weights "$R/best.pt" --train "$DATA/lab_neg" "$DATA/synthetic_wide_neg" "$DATA/synthetic_wide_zero" \
  --val "$DATA/lab_val_neg" --head pooled --augment-passes 1 --self-hidden-visible --out "$R/heads.pt" --threads 2
S=$R/f; mkdir -p "$S"
python -c "import sys; from gatenav.perception.model_files import load_torch, save_torch; ck=load_torch(sys.argv[1]); \
save_torch({'model': ck['model'], 'meta': ck.get('meta', {})}, sys.argv[2])" "$R/heads.pt" "$S/$N.pt"
gatenav export $N --weights "$S/$N.pt" --out "$S/$N.onnx"
gatenav quantize $N --weights "$S/$N.onnx" --calib "$DATA/lab_neg" --calib-augment flight --out "$S/${N}_int8.onnx"
gatenav eval --models $N --weights-dir "$S" --lab-test "$DATA"/lab_test_4[1-4] --unseen "$DATA"/unseen_test_4[56] \
  --no-gate "$DATA"/lab_nogate_4[78] --robustness --robustness-limit 1000 --json "$R/eval.json" > "$R/eval.md"
gatenav eval --models $N --weights-dir "$S" --lab-test "$DATA/lab_test_41" --no-gate "$DATA/unseen_nogate_49" \
  --json "$R/eval_unseen_no_gate.json" > "$R/eval_unseen_no_gate.md"
echo "frontnet_hm: $S (eval in $R/eval.md)"
