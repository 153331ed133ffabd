# Loop-closure weight curriculum (autoloop.curriculum.CurriculumConfig).
# kind: ddpg (the paper's agent) | constant | linear | cosine (ablations)
kind: ddpg
w0: 0.1            # weight at action 0, and before the first step
wF: 1.0            # weight at action 1
# DDPG agent (ignored by the schedules); the values below are the defaults
ema_alpha: 0.5     # L_ema = alpha * L_ema + (1 - alpha) * |L_loop|
reward: loop_ema   # loop_ema (paper) | total_ema | ema_improvement
normalize: true
gamma: 0.9
tau: 0.01
actor_lr: 0.001
critic_lr: 0.01
width: 64
buffer_size: 5000
batch_size: 64
train_every: 30    # agent training rounds every 30 optimisation steps (paper), counted in the run's steps
gradient_steps: 10
learning_starts: 64
noise: gaussian    # gaussian | ou
noise_std_start: 0.2  # exploration std at step 0 (action units); the untrained policy gives w0
noise_std_end: 0.1
exploration_steps: 200  # noise decays linearly over the first 200 optimisation steps (paper: ~200)
ou_theta: 0.15
num_threads: 1
