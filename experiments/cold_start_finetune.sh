#!/usr/bin/env bash
# A cold start without the fusion stage (#35; ModelConfig.fusion_cold_start off: a frame with no history runs
# the single-frame network, a frame with history the stage as shipped): a 1,500-step fine-tune of the
# shipped LEF with it, on the samples and recipe of the intensity study's control (experiments/
# intensity_finetune.sh: --seed 13, one thread, about 35 minutes here), then shipped, exported and scored
# on the real frames and the model card's seeds 0-3 x 40. `bash experiments/cold_start_finetune.sh [OUT]`
set -euo pipefail
S=sim64,sim64,sim64,av2_2x_vlp32c,hdl64e,hdl32e
W=model_src/lef_model/weights
OUT=${1:-runs/lef_no_cold_start}
lef train -o $OUT --init $W/lef.pt --fusion-history-sets --no-fusion-cold-start --seed 13 --steps 1500 \
  --lr 5e-4 --ema 0.999 --rotate-share 0.5 --sensors $S --parked-rows 0.3 --threads 1 --diffusion-sparse \
  --stage-blocks 0,1,1,1
lef ship --checkpoint $OUT/last.pt -o $OUT/shipped.pt
lef export --checkpoint $OUT/shipped.pt -o $OUT/model.onnx
lef eval-real --data ../shared/data/real --threads 1 --model $OUT/model.onnx -o $OUT/eval_real.json
lef eval --seeds 0-3 --frames 40 --score-threshold 0.05 --threads 1 --model $OUT/model.onnx -o $OUT/eval.json
