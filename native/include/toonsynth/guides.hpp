// The two synthesis guides of a frame (paper 3.2 "Synthesis of Appearance"): G_seg, the label image in
// colour, and G_app, the rendered colour smoothed within each label.
#pragma once

#include <opencv2/core.hpp>

namespace toonsynth {

// G_seg: the label image in colour (CV_8UC3 RGB). Background is black; label n = 1..511 gets channel
// values 31 + 32 * digit from the octal digits of n spread over R, G, B (bits 0,3,6 -> R, 1,4,7 -> G,
// 2,5,8 -> B), so any two labels differ by >= 32 levels in some channel and from the background by
// >= 31 in every channel. Throws std::invalid_argument on a label outside 0..511.
cv::Mat segmentation_guide(const cv::Mat& labels);
void segmentation_guide(const cv::Mat& labels, cv::Mat& out);  // reuses out's buffer

// G_app: the joint bilateral filter of an RGBA image (CV_32FC4 straight) with the joint image G_seg,
// evaluated per label so that two labels never mix. G_seg is constant inside a label, so with the
// other labels masked out the range kernel is 1 everywhere that still counts and the filter reduces
// exactly to a normalised Gaussian of std sigma_space (window +-3 sigma) restricted to the pixel's own
// label -- for any sigma_intensity. Filtered in premultiplied alpha; output CV_32FC4 straight alpha,
// zero on the background. sigma_space <= 0 returns the input unfiltered (background zeroed).
inline constexpr double kAppearanceSigmaSpace = 5.0;  // G_app's sigma_space, the boiling control [paper: 5]
cv::Mat appearance_guide(const cv::Mat& rgba, const cv::Mat& labels, double sigma_space = kAppearanceSigmaSpace);
void appearance_guide(const cv::Mat& rgba, const cv::Mat& labels, double sigma_space, cv::Mat& out);  // reuses out

}  // namespace toonsynth
