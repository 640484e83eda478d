# Video-rate uncertainty on a 2-core CPU (docs/benchmarks.md): loaded over
# config/default.yaml with
#   roslaunch bayes_stereo bayes_stereo.launch params_file:=$(rospack find bayes_stereo)/config/video_rate.yaml
# Both variances from one sampling-free pass per frame (docs/propagation.md) and two frames estimated
# side by side, one thread each: 9.7 Hz from a 10 Hz bag at 320x240 (9.9 Hz adding bf16_3d: true on
# a CPU with avx512_bf16), against 5.7 Hz with the defaults' one frame of 2 workers. Each frame takes
# ~200 ms from arrival to publication; the epistemic map ranks pixels less like Monte-Carlo's than
# mode mc does (Pearson 0.54 with T=64; docs/history/2026-12-speed-log.md).
uncertainty_mode: propagation
frames_in_flight: 2
num_workers: 1
