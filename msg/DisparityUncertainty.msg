# Disparity with its uncertainty under one header (the left image's), for consumers that need
# the mean and both variances of the same frame together. Published on `disparity_uncertainty`.
Header header

# How the disparity and its epistemic variance were estimated (node parameter uncertainty_mode,
# dynamic_reconfigure; the mode of this frame):
#   "mc": T Monte-Carlo weight samples; disparity is the mean of the T predicted disparities and
#         epistemic_variance the variance of those T predictions.
#   "propagation": one sampling-free pass that carries a mean and a variance through the network
#         (docs/propagation.md); disparity is the pass's mean (in the default one-pass mode the
#         mean-weights prediction) and epistemic_variance the variance propagated to it; no
#         samples are drawn (num_samples is 1).
string uncertainty_mode

# Disparity, px, with f, T, search range and valid window (same content as the `disparity`
# topic): the mean of the T samples ("mc") or the propagated mean ("propagation").
stereo_msgs/DisparityImage disparity

# 32FC1, px^2, same size as disparity.image. aleatoric_variance: the mean predicted (aleatoric)
# variance of the T samples ("mc") or the one the propagation pass's mean predicts ("propagation").
# epistemic_variance: the variance of the T predictions ("mc") or the propagated variance
# ("propagation"). Their sum is the total predictive variance.
sensor_msgs/Image aleatoric_variance
sensor_msgs/Image epistemic_variance

# Sampling: T requested and predictions actually run (1 for a deterministic model and in
# propagation mode).
uint32 num_samples_requested
uint32 num_samples

# The model: its name (checkpoint stem or random:<variant>:<preset>) and whether its weights are
# untrained (random initialisation).
string model_name
bool random_weights

# Factor the pair was scaled by before the network (1 = full resolution); outputs are always at the
# input resolution.
float32 input_scale

# Timings, ms: core estimate() wall time, its per-sample share, time the frame waited in the queue,
# arrival at the node (synchroniser callback) to publish (steady wall clock), and header stamp to
# publish (ros::Time, so sim time when use_sim_time is set).
float64 inference_ms
float64 ms_per_sample
float64 queue_ms
float64 node_latency_ms
float64 latency_ms
