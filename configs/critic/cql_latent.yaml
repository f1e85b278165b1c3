# Latent plan critic after TACO-RL: plan VAE warm start, then twin CQL(H) Q(s, z).
# Mirrors rl.critics.CriticConfig defaults field for field (tests/rl/critics/test_config_train.py).
# Fields marked (mc) are ignored by this variant; cql_latent always uses two Q nets.
name: cql_latent
ensemble_size: 5          # (mc) members K
hidden_sizes: [256, 256]  # value MLP: MC members / each Q net
loss: mse                 # (mc) mse | hl_gauss; cql_latent requires mse
num_bins: 51              # (mc) HL-Gauss bins
hl_gauss_sigma: 0.75      # (mc) Gaussian width in bin widths; 0 = two-hot
value_margin: 0.1         # (mc) HL-Gauss support = training returns' range +- this fraction
bootstrap: true           # (mc) Poisson(1) online bootstrap weights per member
stop_fraction: 0.15       # (mc) training episodes held back for early stopping (0: train all epochs)
patience: 8               # (mc) epochs without a better stopping-set loss before stopping
chunk_frame: absolute     # absolute | relative (minus current tool positions) | object (minus object_block)
object_block: null        # state block of the object's position, for chunk_frame=object (e.g. cube_pos_camera)
use_pose: true
use_joints: false
lr: 0.0003
batch_size: 256
epochs: 50                # MC epochs, or CQL epochs after vae_epochs
weight_decay: 0.0
grad_clip_norm: 10.0      # 0 disables
gamma: 0.99               # must equal the dataset's discount (cql_latent checks it)
seed: 0
device: auto              # auto | cpu | cuda
eval_batch_size: 8192
latent_dim: 16            # (cql_latent) plan size, tanh-squashed to [-1, 1]
vae_hidden_sizes: [256, 256]
vae_epochs: 5             # (cql_latent) VAE/BC warm-start epochs before CQL
vae_lr: 0.001
kl_weight: 0.001          # beta
kl_balance: 0.8           # alpha of KL balancing (prior side)
tau: 0.005                # target-net Polyak rate
cql_weight: 1.0           # conservative weight
cql_num_random: 4         # uniform negatives in [-1, 1]^latent_dim per state
cql_temperature: 1.0
