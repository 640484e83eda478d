# Defaults of the bayes_stereo/disparity nodelet and bayes_stereo_node (private parameters).
# Loaded by the launch files; NodeOptions in include/bayes_stereo/node_options.hpp mirrors them
# (a test keeps the two equal). Every value is validated at start: a bad one is a fatal error.

# Checkpoint path (absolute, or relative to the package), or random:<variant>:<preset>[:seed]
# for untrained weights (e.g. random:probabilistic:tiny in tests).
model: models/fast_probabilistic_guided_window3.pt

# Sampling (dynamic_reconfigure: num_samples, uncertainty_mode).
num_samples: 8          # T >= 1 Monte-Carlo predictions per frame (1 is used for deterministic models)
uncertainty_mode: mc    # mc (T samples) or propagation (one sampling-free pass, docs/propagation.md)
num_workers: 2          # W >= 1 threads sharing one frame's T samples
threads_per_worker: 1   # intra-op threads of each worker
# Frames processed at once (1-8), each with its own model copy and num_workers x threads_per_worker
# threads, published in arrival order. 2 with num_workers 1 raises throughput on 2 cores at the cost
# of latency (config/video_rate.yaml).
frames_in_flight: 1
seed: 0                 # base seed of the per-sample random streams (>= 0)
# Monte-Carlo draws (start-up only): independent, or antithetic (samples 2k, 2k+1 mirror one draw
# about the posterior mean: a less noisy mean disparity, a noisier epistemic variance; an odd T's
# last sample is unpaired).
mc_sampling: independent
# Guided models (SGBM-hinted cost volume, docs/design.md): sgbm = hints from SGBM's left-right
# checked pixels, the pair padded on the left so the leftmost columns get them too (SGBM on a
# 416x240 pair at 320x240), none = no hints. Ignored by models without hint channels.
hints: sgbm
# 3D convolutions in bfloat16 through oneDNN (start-up only, process-wide for this package's
# convs), disparities ~0.07 px from float. It turns off the float Winograd and direct loops, which
# are faster on the CPUs measured (docs/history/2026-12-benchmarks-zen5.md). A CPU without avx512bw/vl/dq cannot run
# oneDNN's bf16 convs: there the node warns and runs float.
bf16_3d: false

# Input, as stereo_image_proc (image transport: ~image_transport, default raw).
approximate_sync: false # ApproximateTime instead of ExactTime synchronisation of the four inputs
# Image under left/ and right/: auto = image_rect_color while it is advertised, else image_rect
# (the network was trained on colour; image_proc publishes both), or a name such as image_rect.
image_topic: auto
queue_size: 5           # synchroniser queue (messages)
max_stamp_skew: 0.5     # s: approximate_sync drops left/right sets further apart (0 = no limit)
max_pending: 1          # frames waiting for the worker; a newer frame replaces the oldest waiting one
input_scale: 1.0        # (0, 1]: the pair is scaled by this before the network (outputs stay full size)
# Pixel budget of the network input (px; 0 = none): larger pairs are scaled to fit (640x480 ->
# 416x312, 752x480 -> 451x288, 1280x720 -> 481x270 at 130000), which keeps the default model at
# >= 5 Hz in MC mode (T = 8) on a 2-core AVX-512 CPU (docs/benchmarks.md, docs/node.md). The node
# logs the budget that holds 10 Hz and 5 Hz on its own CPU: lower it on a slower one (AVX2 only:
# ~105000).
max_input_pixels: 130000
# How the outputs reach the input size: joint_bilateral (from the network's own output grid, half
# its input size, guided by the full-size left image; variances as the mixture's) or bilinear (the
# network's bilinear output, then resized).
upsampling: joint_bilateral
# Head levels the inference soft-argmin averages around each pixel's most probable level (a
# mode, not the mean of two modes at an edge): -1 = the checkpoint's softargmin_window, 0 = all.
softargmin_window: -1
# Fuse the outputs with SGBM's left-right-checked disparity of the pair at its own size: where a
# checked pixel lies within 3 sigma (and 6 px) of the network's, it updates the network's Gaussian
# (a Kalman update: sub-pixel precision from the full-size images, a smaller variance). Costs one
# SGBM of the full-size pair per frame (none without budget scaling: the hints' SGBM is reused).
sgbm_fusion: true
# px^2: the variance assumed of a checked SGBM disparity in that update (0, 100].
fusion_measurement_variance: 1.0

# Outputs (dynamic_reconfigure: max_sigma, viz_*).
# Outgoing queue per output topic (messages): when a subscriber falls behind, roscpp drops the
# oldest queued output beyond this many. Small keeps a live robot's outputs fresh; a recorder that
# must keep every frame (rosbag record on a loaded machine) wants more.
publish_queue_size: 2   # outgoing queue per output topic (messages); raise it to record every frame
max_sigma: 2.0          # px: disparity_confident and depth_confident mark pixels whose sigma exceeds this invalid
viz_auto_range: true    # viz/*: running-percentile ranges (disparity 2-98%, sigmas 1-90%) instead of the fixed ones below
viz_disparity_min: 0.0  # px: viz/disparity colour range start
viz_disparity_max: 0.0  # px; 0 = the model's max disparity
viz_aleatoric_std_max: 4.0  # px: viz/aleatoric_std colour range end
viz_epistemic_std_max: 2.0  # px: viz/epistemic_std colour range end

# Online self-supervised adaptation (start-up only; services ~save_adapted_model and
# ~reset_adaptation, std_srvs/Trigger): a background lane adapts a copy of the weights to the
# frames it sees (photometric + SGBM proxy + KL, as the adapt tool) and the inference lanes take a
# version only when a guard on held-back recent frames finds it no worse. Refuses flat, frozen,
# swapped and unmatched views. Off until measured (docs/node.md).
online_adaptation: false
adaptation_period: 4    # processed frames per adaptation step (its CPU share)
adapted_model_path: ""  # where ~save_adapted_model writes; resumed from at start-up when present

# Diagnostics and logging.
diagnostic_period: 1.0  # s between /diagnostics updates (wall clock)
error_throttle: 5.0     # s: the same input problem is logged at most once per this period
