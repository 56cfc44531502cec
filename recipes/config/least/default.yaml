# LEAST ("learn to stop", ICML 2025): shared by the TD3, SAC and REDQ recipes.
# Defaults are the paper's (Appendix B, docs/design.md §4). A `null` is filled per task and algorithm from
# torchrl_least/training/presets.py, unless given on the command line.
enabled: true            # false: the vanilla algorithm from the same script (no transform, noise at σ*)
start_frames: null       # frames before LEAST may cut; null: the paper's start for the task, kept as a
                         # fraction of a 1M-frame run (TD3 0.6M, Ant 0.75M, HalfCheetah 0.25M; SAC/REDQ 0.5M, Ant 0.65M, HalfCheetah 0.25M)
init_episodes: 150       # K, episodes the reflection sets need before LEAST cuts; also the smallest active size
max_episodes: null       # capacity of the reflection sets (largest active size); null: 2 × init_episodes
omega_scale: null        # scale of the loss ratio ω; null: the task's (0.5; SAC/REDQ Humanoid 0.7, SAC HalfCheetah 0.6)
statistic: median        # ε and the TD-error centre: median (paper) or mean (ablation of Fig. q_line)
use_td_weight: true      # weight ε by ω = omega_scale · median(B_G) / G (Eq. 2); false: Q-only rule τ = ε (Eq. 1)
clip: band               # bound of τ (docs/design.md §3): band clips ω to omega_band, so τ ∈ [0.25 ε, 0.75 ε] (ε < 0:
                         # [ε/0.25, ε/0.75]); column clips τ to the step's [min, max] of B_Q (the first version's
                         # rule, an ablation); none leaves Eq. 2 unbounded
omega_band: [0.25, 0.75] # (low, high) of the band, 0 < low <= high (Appendix B's 0.25 / 0.75 × median Q)
q_reduction: min         # Q̂ from the critics: min (clipped double Q, the paper's footnote) or mean
entropy_gamma: 0.05      # γ of the entropy-aware resizing (§3.2.3); null disables resizing
entropy_every: 1000      # frames between two entropy measurements of B_Q
resize_step: 10          # h, episodes added to / removed from the active set per entropy decision
entropy_baseline: null   # H̄; null: the first entropy measured once LEAST is active
entropy_bins: 32         # bins of the histogram whose entropy is measured
noise_window: 50         # m, the last episodes the stop rate β is computed over
early_step: null         # e, a cut before this step counts as early for β; null: 0.5 L (TD3) / 0.4 L (SAC, REDQ),
                         # the paper's 500 / 400 at L = 1000
noise_only: false        # true: LEAST never cuts (shadow mode), but its would-cuts drive β and so the noise
                         # schedule exactly as cuts would: what LEAST's noise alone does on a task
