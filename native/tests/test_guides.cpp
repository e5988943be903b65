// The guides G_seg and G_app (guides.hpp).
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <iostream>
#include <opencv2/imgproc.hpp>
#include <opencv2/ximgproc.hpp>
#include <random>

#include "toonsynth/guides.hpp"
#include "toonsynth/raster.hpp"

namespace toonsynth {
namespace {

using namespace testing;

TEST(SegmentationGuide, PaletteColoursAreFarApart) {
  cv::Mat labels(1, 512, CV_32SC1);
  for (int n = 0; n < 512; ++n) labels.at<int>(0, n) = n;
  const cv::Mat seg = segmentation_guide(labels);
  int min_pair = 255, min_background = 255;
  for (int a = 1; a < 512; ++a) {
    const cv::Vec3b ca = seg.at<cv::Vec3b>(0, a);
    for (int ch = 0; ch < 3; ++ch) min_background = std::min(min_background, int(ca[ch]));
    for (int b = a + 1; b < 512; ++b) {
      const cv::Vec3b cb = seg.at<cv::Vec3b>(0, b);
      int largest = 0;
      for (int ch = 0; ch < 3; ++ch) largest = std::max(largest, std::abs(int(ca[ch]) - int(cb[ch])));
      min_pair = std::min(min_pair, largest);
    }
  }
  EXPECT_EQ(seg.at<cv::Vec3b>(0, 0), cv::Vec3b(0, 0, 0));
  EXPECT_GE(min_pair, 32);
  EXPECT_GE(min_background, 31);
  labels.at<int>(0, 3) = 512;
  EXPECT_THROW(segmentation_guide(labels), std::invalid_argument);
}

TEST(AppearanceGuide, NeverMixesTwoLayers) {
  // Two layers side by side, each textured in its own channel only: after filtering, no pixel of one
  // layer may carry any of the other layer's channel.
  const cv::Size size(80, 60);
  cv::Mat rgba(size, CV_32FC4), labels(size, CV_32SC1);
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> noise(0.2f, 0.8f);
  for (int i = 0; i < size.height; ++i)
    for (int j = 0; j < size.width; ++j) {
      const bool left = j < 37 + (i % 7);  // a ragged border
      labels.at<int>(i, j) = left ? label_id(0, 0) : label_id(1, 0);
      rgba.at<cv::Vec4f>(i, j) = left ? cv::Vec4f(noise(rng), 0, 0, 1) : cv::Vec4f(0, 0, noise(rng), 1);
    }
  const cv::Mat app = appearance_guide(rgba, labels, 5.0);
  for (int i = 0; i < size.height; ++i)
    for (int j = 0; j < size.width; ++j) {
      const cv::Vec4f p = app.at<cv::Vec4f>(i, j);
      const bool left = labels.at<int>(i, j) == label_id(0, 0);
      EXPECT_EQ(left ? p[2] : p[0], 0.0f) << i << "," << j;
      EXPECT_GE(left ? p[0] : p[2], 0.2f);
      EXPECT_LE(left ? p[0] : p[2], 0.8f);
      EXPECT_FLOAT_EQ(p[3], 1.0f);
    }
  // Flat layers stay exactly flat, and it did smooth: the noise's spread dropped.
  cv::Scalar mean_in, std_in, mean_out, std_out;
  cv::Mat red_in, red_out;
  cv::extractChannel(rgba(cv::Rect(0, 0, 30, 60)), red_in, 0);
  cv::extractChannel(app(cv::Rect(0, 0, 30, 60)), red_out, 0);
  cv::meanStdDev(red_in, mean_in, std_in);
  cv::meanStdDev(red_out, mean_out, std_out);
  EXPECT_LT(std_out[0], 0.25 * std_in[0]);
}

TEST(AppearanceGuide, MatchesOpenCvJointBilateralInsideOneLabel) {
  // Inside one label the joint image is constant: OpenCV's joint bilateral filter is then a spatial
  // Gaussian over a disk of diameter 6 sigma + 1, our filter one over the square window.
  const cv::Size size(120, 120);
  cv::Mat rgb(size, CV_32FC3);
  cv::randu(rgb, 0.0f, 1.0f);
  cv::GaussianBlur(rgb, rgb, cv::Size(0, 0), 2.0);
  cv::Mat rgba;
  cv::cvtColor(rgb, rgba, cv::COLOR_RGB2RGBA);
  const cv::Mat labels(size, CV_32SC1, cv::Scalar(label_id(3, 0)));
  const cv::Mat ours = appearance_guide(rgba, labels, 5.0);
  cv::Mat seg;
  segmentation_guide(labels).convertTo(seg, CV_32FC3);
  cv::Mat theirs;
  cv::ximgproc::jointBilateralFilter(seg, rgb, theirs, 31, 1.0, 5.0);
  double worst = 0;
  for (int i = 20; i < 100; ++i)
    for (int j = 20; j < 100; ++j)
      for (int ch = 0; ch < 3; ++ch)
        worst = std::max(worst, double(std::abs(ours.at<cv::Vec4f>(i, j)[ch] - theirs.at<cv::Vec3f>(i, j)[ch])));
  std::cout << "[ vs OpenCV jointBilateralFilter ] max difference " << worst << "\n";
  EXPECT_LT(worst, 0.01);
}

}  // namespace
}  // namespace toonsynth
