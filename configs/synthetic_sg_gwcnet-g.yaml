# The main job (`make train`): SG-GwcNet-g on a small generated synthetic set, 400 steps, about 10 min on
# 2 CPU cores (numbers in the README). GwcNet-g's group-wise correlation volume starts matching within a few
# hundred steps where MSNet2D (configs/synthetic_sg_msnet2d.yaml) mostly learns the disparity prior, and the
# classifier weights scaled by 0.1 at initialisation (head_init_scale) start SG from wide distributions
# instead of the near one-hots of the official initialisation (300 steps on the older generator: held-out
# EPE 3.92 px with it, 5.51 px without, 4.50 px for the smooth-L1 baseline).
# Run: make train   (or: python scripts/train.py --config configs/synthetic_sg_gwcnet-g.yaml)


# ---- model
backbone: gwcnet-g
max_disp: 64
loss: sg
d_ext: 16
interpolation: bilinear
sigma: 0.5
sg_lambda: 0.5
head_init_scale: 0.1

# ---- data
dataset: synthetic
synthetic_pairs: 400
synthetic_test_pairs: 16
synthetic_size: [96, 192]
synthetic_max_disp: 64
synthetic_seed: 0
synthetic_textures: mixed
synthetic_photometric: true
crop_size: [64, 128]
augment: crop
batch_size: 4

# ---- optimisation
optimizer: adamw
lr: 0.001
weight_decay: 0.01
lr_schedule: constant
max_steps: 400
seed: 1

# ---- output
output_dir: outputs/sg-gwcnet-g-synthetic
checkpoint_every: 100
checkpoints_total_limit: 2
eval_every: 100
logging_every: 10
