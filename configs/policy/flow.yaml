# Conditional flow-matching chunk policy (rl.policies.flow). Mirrors rl.policies.flow.FlowConfig;
# `name` and `checkpoint` are read by rl.policies.load, the rest by rl.policies.flow.train_flow.
name: flow
checkpoint: null          # path of a trained .pt (set to load; training writes one)
hidden: 256               # width of the velocity MLP and the observation encoder
depth: 3                  # hidden layers of the velocity MLP
time_dim: 32              # sinusoidal time embedding size (even)
num_steps: 10             # Euler steps at sampling time
target_frame: absolute    # absolute | delta (positions relative to the current pose, per arm)
time_sampling: uniform    # uniform: t ~ U(0,1) | logit_normal: t = sigmoid(N(0,1))
lr: 3.0e-4
weight_decay: 1.0e-4
epochs: 50
batch_size: 256
grad_clip: 1.0            # max global grad norm; <= 0 disables
seed: 0
device: auto              # auto -> cuda if available, else cpu
