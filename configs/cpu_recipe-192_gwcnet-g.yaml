# The 192 px CPU recipe: SG-GwcNet-g over the official networks' full range, fine-tuned from the 96 px
# shipped model (GwcNet-g's weights do not depend on max_disp: the range only sets the number of bins).
# Why these choices (measured on 2 CPU cores, see docs/learning_curves.md):
#  - init_from the shipped model with a fresh schedule: it already matches, so the run spends its steps on
#    the new range and the new scene types instead of learning matching again;
#  - 320x640 scenes up to 190 px from generator 3 (thin structures, curved, textureless and repeated-pattern
#    surfaces, JPEG, noise, exposure, vignetting, defocus, sub-pixel vertical shift), held out by range;
#  - 96x320 crops: a 150 px shift keeps 170 of the 320 columns with their match inside the crop;
#  - the shipped model's own scenes mixed in (synthetic_mix_*: the first 1000 training pairs of the 96 px
#    recipe's set, whose held-out pairs stay unseen; half the training split), and AdamW at 1e-4 with a
#    50-step warm-up and a cosine decay over 800 steps. Why: the shipped weights put into a 192 px range
#    score 8.95 px on the 96 px recipe's held-out set (3.81 -> 10.07 px below 10 px) before any step, and
#    the fine-tune is what wins the small disparities back; the first run (5e-4, 1500 generator-3 pairs only,
#    600 steps) got that set to 7.30 px, the second (1e-4, 500 mixed-in pairs, 450 steps) to 6.12 px, the
#    third (these settings, stopped at step 750) to 6.14 px, better below 10 px and worse above
#    (docs/learning_curves.md: the soft-argmax's far tail, not the step count, is what holds the low band back);
#  - disparity_weight 0.004: a smooth-L1 term on each head's soft-argmax disparity beside SG, which charges the
#    far tail's pull on the mean directly. 0.004 gives the two terms equal gradient norms at the start (the
#    shipped weights at range 192, 8 batches of these crops: |grad smooth-L1| / |grad SG| median 272, 58-421);
#    the fourth run is the third with this one change (same start, data, schedule and seed), and it was the
#    shipped model (96 px set 5.42 px / 24.86 % bad-2, 192 px set 19.67 px / 50.36 %; the third run: 6.14 / 33.68,
#    21.64 / 64.02). Since then init_from points at a 192 px model: a rerun adds training to the shipped weights;
#  - disparity_weight 0.01 since the fifth run: from the fourth run's model, a fresh 800-step schedule with the
#    weight raised from 0.004 gave 96 px set 5.02 px / 22.05 % bad-2, 192 px set 18.72 px / 45.43 %; it is the
#    shipped model, so the next rerun starts from it;
#  - 0.02 was tried in the sixth run (from the fifth run's model, same schedule): better on five of the six overall
#    held-out numbers (96 px set 4.79 px / 20.25 % bad-2) but worse on the 192 px set's EPE (18.93 against 18.72 px,
#    from its low band), so not shipped and the recipe stays at 0.01;
#  - the seventh run restarted the sixth run's step 600 on a fresh 600-step schedule: the best 96 px set so far
#    (4.41 px / 20.20 % bad-2) but 19.49 px on the 192 px set, so not shipped either (docs/learning_curves.md);
#  - the eighth run (from the seventh run's step 600, peak lr 5e-5, seed 8, 600 steps) is the shipped model, chosen on
#    64 held-out pairs of this recipe (--test-pairs 64): 18.99 px / 41.79 % bad-2 against 19.54 / 43.45, 96 px set
#    4.30 / 19.73; a rerun from it: --init-from pretrained/sg-stereo-synthetic --disparity-weight 0.02 --lr 5e-5;
#  - the ninth run (that rerun with seed 9, 600 steps) was not shipped: 64-pair EPE 18.64 px but bad-2 41.95 %
#    against 41.79 %, and 96 px set bad-2 20.31 against 19.73 % (docs/learning_curves.md);
#  - the tenth run (the ninth with edge_weight 3: near-edge pixels weigh 3 times in the loss) was not shipped either:
#    64-pair 18.96 px / 43.34 % bad-2, 96 px set 4.48 / 21.07, worse than the ninth run on every overall number, so
#    edge_weight stays at its default 1; on a CPU with native bf16, --mixed_precision bf16 runs the recipe's step in
#    0.61x the time with the same curve (docs/learning_curves.md);
#  - runs eleven to fourteen added refinement: guided (a full-resolution refinement from the left image); it learned no
#    correction, alone on the frozen network (2500 steps) or trained with it (600 steps), so it is not in the recipe; in
#    the fourteenth its capped smooth-L1 (8 px) trained the network instead: bad-2 41.79 -> 37.44 % on 64 pairs, 19.73 ->
#    16.16 % on the 96 px set, but EPE 18.99 -> 19.68 px from the far errors, so not shipped (docs/learning_curves.md);
#  - each session resumes it with --resume latest, or restarts from the newest shipped weights with
#    init_from and a fresh schedule.
# Run: python scripts/train.py --config configs/cpu_recipe-192_gwcnet-g.yaml

# ---- model
backbone: gwcnet-g
max_disp: 192
loss: sg
d_ext: 16
interpolation: bilinear
sigma: 0.5
sg_lambda: 0.5
disparity_weight: 0.01
init_from: pretrained/sg-stereo-synthetic

# ---- data
dataset: synthetic
synthetic_pairs: 1000
synthetic_test_pairs: 16
synthetic_size: [320, 640]
synthetic_max_disp: 190
synthetic_seed: 0
synthetic_generator: "3"
synthetic_textures: mixed
synthetic_photometric: true
synthetic_mix_pairs: 1000
synthetic_mix_size: [256, 512]
synthetic_mix_max_disp: 96
synthetic_mix_generator: "2"
crop_size: [96, 320]
augment: crop
batch_size: 2

# ---- optimisation
optimizer: adamw
lr: 0.0001
weight_decay: 0.01
lr_schedule: cosine:50
max_steps: 800
seed: 1

# ---- output
output_dir: outputs/sg-stereo-synthetic-192
model_name: sg-stereo-synthetic-192
checkpoint_every: 100
checkpoints_total_limit: 8
eval_every: 200
logging_every: 10
