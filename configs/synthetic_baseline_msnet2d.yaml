# The baseline of the package defaults (configs/synthetic_sg_msnet2d.yaml): official smooth-L1 loss, d_ext 0, trilinear:
# MSNet2D on a generated synthetic SceneFlow-format set (cached in .cache/synthetic), a few minutes on
# 2 CPU cores, evaluated on held-out synthetic pairs before and after training.


# ---- model
backbone: msnet2d
max_disp: 64
loss: smooth_l1
d_ext: 0
interpolation: trilinear

# ---- data
dataset: synthetic
synthetic_pairs: 400
synthetic_test_pairs: 16
synthetic_size: [96, 192]
synthetic_max_disp: 64
synthetic_seed: 0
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
output_dir: outputs/baseline-msnet2d-synthetic
checkpoint_every: 100
checkpoints_total_limit: 2
eval_every: 0
logging_every: 10
