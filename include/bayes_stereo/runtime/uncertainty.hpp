#pragma once

#include <opencv2/core.hpp>

namespace bayes_stereo::core {

// Units of the uncertainty outputs, in one place. LibTorch-free: the ROS layer may
// include it.
//
// The aleatoric head outputs s per pixel and is trained with the Laplace negative log-likelihood
// 0.5 e^{-s} |r| + 0.5 s (src/lab/trainer.cpp, Kendall & Gal's L1 form), which is minimised at
// e^s = E|r|: e^s is the scale b (px) of a Laplace distribution of the residual r, and s its log
// scale. A Laplace(b) variable has variance 2 b^2, so the aleatoric variance of one sample is
// 2 e^{2s} px^2. Everything published or written as a variance is that (times the checkpoint's
// post-hoc sigma_scale^2, see SampleSource::varianceScale()).

/// \brief Aleatoric variance (px^2) of one sample from the head's log Laplace scale `s`
/// (s = log b, b in px): the Laplace variance 2 e^{2s}.
double aleatoricVarianceFromLogScale(double s);

/// \brief The same per pixel: `log_scale` CV_32FC1 -> `variance` CV_32FC1 (px^2), same size.
/// `variance` may not alias `log_scale`. Throws InputError on another type.
void aleatoricVarianceFromLogScale(const cv::Mat& log_scale, cv::Mat& variance);

/// \brief Laplace scale b (px) of a Laplace distribution with variance `variance` (px^2):
/// sqrt(variance / 2). The predictive distribution the calibration metrics assume.
double laplaceScaleFromVariance(double variance);

/// \brief Probability that a Laplace variable lies within +-k standard deviations of its centre:
/// 1 - e^{-sqrt(2) k} (k >= 0; 75.7% at k = 1, 94.1% at k = 2).
double laplaceCoverage(double k);

/// \brief Inverse of laplaceCoverage(): the half-width k (in standard deviations) of the central
/// interval with probability `p` in [0, 1): -ln(1 - p) / sqrt(2).
double laplaceHalfWidth(double p);

/// \brief First-order depth standard deviation (m) from a disparity standard deviation `sigma_d`
/// (px) at depth `z` (m), focal length `fx` (px) and baseline `baseline` (m):
/// sigma_z = |dZ/dd| sigma_d = z^2 / |fx baseline| sigma_d (from z = fx baseline / d).
double depthSigmaFromDisparitySigma(double z, double fx, double baseline, double sigma_d);

}  // namespace bayes_stereo::core
