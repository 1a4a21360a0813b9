# The CPU recipe: SG-GwcNet-g on the synthetic scenes (natural and procedural textures, 0-91 px), the
# shipped default model (pretrained/sg-stereo-synthetic) is this run.
# Why these choices (measured on 2 CPU cores, see docs/learning_curves.md):
#  - GwcNet-g: its group-wise correlation volume starts matching within a few hundred steps, where MSNet2D
#    mostly learns the disparity prior in the same time;
#  - head_init_scale 0.1: the official initialisation starts SG from near one-hot distributions; scaled
#    classifier weights start it from wide ones (300-step GwcNet-g runs: held-out EPE 3.92 px against 5.51 px
#    with the official initialisation and 4.50 px for the smooth-L1 baseline);
#  - 64x192 crops, batch 4: wide crops keep matches for disparities up to ~90 px at 2.3 s per step;
#  - cosine schedule with a short warm-up, AdamW 1e-3.
# Run: python scripts/train.py --config configs/cpu_recipe_gwcnet-g.yaml   (about 1.5 h on 2 cores)

# ---- model
backbone: gwcnet-g
max_disp: 96
loss: sg
d_ext: 16
interpolation: bilinear
sigma: 0.5
sg_lambda: 0.5
head_init_scale: 0.1

# ---- data
dataset: synthetic
synthetic_pairs: 1500
synthetic_test_pairs: 16
synthetic_size: [256, 512]
synthetic_max_disp: 96
synthetic_seed: 0
synthetic_textures: mixed
synthetic_photometric: true
crop_size: [64, 192]
augment: crop
batch_size: 4

# ---- optimisation
optimizer: adamw
lr: 0.001
weight_decay: 0.01
lr_schedule: cosine:100
max_steps: 2000
seed: 1

# ---- output
output_dir: outputs/sg-stereo-synthetic
model_name: sg-stereo-synthetic
checkpoint_every: 200
checkpoints_total_limit: 2
eval_every: 400
logging_every: 20
