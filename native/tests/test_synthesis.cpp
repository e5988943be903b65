#include <gtest/gtest.h>

#include <cmath>
#include <iostream>
#include <opencv2/imgproc.hpp>
#include <random>

#include "toonsynth/synthesis.hpp"

using namespace toonsynth;

namespace {

// A painterly-looking texture: random strokes over a smooth colour field (seeded, so tests are fixed).
cv::Mat texture(int h, int w, unsigned seed, cv::Scalar base = cv::Scalar(150, 110, 70)) {
  std::mt19937 rng(seed);
  std::uniform_int_distribution<int> ux(0, w - 1), uy(0, h - 1), uc(-70, 70), ul(2, 7);
  cv::Mat img(h, w, CV_8UC3, base);
  for (int i = 0; i < h * w / 6; ++i) {
    const cv::Point a(ux(rng), uy(rng));
    const cv::Point b = a + cv::Point(ul(rng), ul(rng) / 2);
    cv::line(img, a, b, base + cv::Scalar(uc(rng), uc(rng), uc(rng)), 1 + (i % 2));
  }
  return img;
}

// Positions as colours: makes every source location distinguishable.
cv::Mat ramp(int h, int w) {
  cv::Mat g(h, w, CV_8UC3);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) g.at<cv::Vec3b>(y, x) = cv::Vec3b(x * 255 / (w - 1), y * 255 / (h - 1), 128);
  return g;
}

double psnr(const cv::Mat& a, const cv::Mat& b) {
  cv::Mat d;
  cv::absdiff(a, b, d);
  d.convertTo(d, CV_64F);
  const double mse = cv::mean(d.mul(d))[0];
  return mse == 0 ? INFINITY : 10 * std::log10(255.0 * 255.0 / mse);
}

bool same_bytes(const cv::Mat& a, const cv::Mat& b) {
  return a.size() == b.size() && a.type() == b.type() && cv::norm(a, b, cv::NORM_INF) == 0;
}

}  // namespace

TEST(Synthesis, IdentityReproducesTheStyle) {
  SynthesisExemplar ex{texture(64, 80, 1), {ramp(64, 80)}};
  const SynthesisResult res = synthesize({ex}, {ex.guides[0]}, {}, SynthesisParams{});
  ASSERT_EQ(res.image.size(), ex.style.size());
  ASSERT_EQ(res.image.type(), CV_8UC3);
  EXPECT_GE(psnr(res.image, ex.style), 40.0);
}

TEST(Synthesis, FloatImagesGiveFloatOutput) {
  SynthesisExemplar ex{texture(40, 40, 2), {ramp(40, 40)}};
  cv::Mat style_f, guide_f;
  ex.style.convertTo(style_f, CV_32F, 1 / 255.0);
  ex.guides[0].convertTo(guide_f, CV_32F, 1 / 255.0);
  const SynthesisResult res = synthesize({{style_f, {guide_f}}}, {guide_f}, {}, SynthesisParams{});
  ASSERT_EQ(res.image.type(), CV_32FC3);
  cv::Mat back;
  res.image.convertTo(back, CV_8U, 255.0);
  EXPECT_GE(psnr(back, ex.style), 40.0);
}

TEST(Synthesis, HardSegmentationGuideKeepsLabelsApart) {
  // source: label 0 on the left (warm texture), 255 on the right (cool); target: a disc of 255 in 0
  const int h = 64, w = 64;
  cv::Mat style = texture(h, w, 3), seg_src(h, w, CV_8U, cv::Scalar(0));
  texture(h, w, 4, cv::Scalar(60, 90, 170))(cv::Rect(w / 2, 0, w / 2, h)).copyTo(style(cv::Rect(w / 2, 0, w / 2, h)));
  seg_src(cv::Rect(w / 2, 0, w / 2, h)).setTo(255);
  cv::Mat seg_tgt(72, 72, CV_8U, cv::Scalar(0));
  cv::circle(seg_tgt, cv::Point(36, 36), 22, cv::Scalar(255), cv::FILLED);
  SynthesisParams p;
  p.guide_weights = {2.0f};
  const SynthesisResult res = synthesize({{style, {seg_src}}}, {seg_tgt}, {}, p);
  int leaks = 0;
  for (int y = 0; y < seg_tgt.rows; ++y)
    for (int x = 0; x < seg_tgt.cols; ++x) {
      const cv::Vec3i m = res.nnf.at<cv::Vec3i>(y, x);
      ASSERT_EQ(m[0], 0);
      leaks += seg_src.at<uint8_t>(m[2], m[1]) != seg_tgt.at<uint8_t>(y, x);
    }
  EXPECT_LE(leaks, 0.01 * seg_tgt.total()) << leaks << " of " << seg_tgt.total() << " pixels took the other label";
}

TEST(Synthesis, SameResultForOneAndTwoThreadsAndRepeatedRuns) {
  SynthesisExemplar ex{texture(70, 60, 5), {ramp(70, 60), texture(70, 60, 6)}};
  const std::vector<cv::Mat> target = {ramp(50, 90), texture(50, 90, 7)};
  SynthesisParams p;
  p.seed = 42;
  p.threads = 1;
  const SynthesisResult one = synthesize({ex}, target, {}, p);
  p.threads = 2;
  const SynthesisResult two = synthesize({ex}, target, {}, p);
  const SynthesisResult again = synthesize({ex}, target, {}, p);
  EXPECT_TRUE(same_bytes(one.image, two.image));
  EXPECT_TRUE(same_bytes(one.nnf, two.nnf));
  EXPECT_TRUE(same_bytes(two.image, again.image));
  p.seed = 43;
  EXPECT_FALSE(same_bytes(one.image, synthesize({ex}, target, {}, p).image));
}

TEST(Synthesis, MaskLimitsSynthesisAndBecomesAlpha) {
  SynthesisExemplar ex{texture(48, 48, 8), {ramp(48, 48)}};
  cv::Mat mask(48, 48, CV_8U, cv::Scalar(0));
  cv::rectangle(mask, cv::Rect(10, 12, 20, 24), cv::Scalar(255), cv::FILLED);
  const SynthesisResult res = synthesize({ex}, {ex.guides[0]}, mask, SynthesisParams{});
  ASSERT_EQ(res.image.type(), CV_8UC4);
  std::vector<cv::Mat> ch;
  cv::split(res.image, ch);
  EXPECT_TRUE(same_bytes(ch[3], mask));
  cv::Mat outside = ~mask;
  for (int k = 0; k < 3; ++k) EXPECT_EQ(cv::countNonZero(ch[k] & outside), 0);
  EXPECT_EQ(res.nnf.at<cv::Vec3i>(0, 0), cv::Vec3i(-1, -1, -1));
  cv::Mat rgb;
  cv::merge(std::vector<cv::Mat>(ch.begin(), ch.begin() + 3), rgb);
  EXPECT_GE(psnr(rgb(cv::Rect(10, 12, 20, 24)), ex.style(cv::Rect(10, 12, 20, 24))), 35.0);
}

TEST(Synthesis, SeveralExemplarsEachUsedWhereItsGuideFits) {
  // exemplar 0 holds label 0 (black guide), exemplar 1 label 255: the target's halves must come from each
  const cv::Mat black(40, 40, CV_8U, cv::Scalar(0)), white(30, 50, CV_8U, cv::Scalar(255));
  std::vector<SynthesisExemplar> ex = {{texture(40, 40, 9), {black}}, {texture(30, 50, 10, cv::Scalar(60, 90, 170)), {white}}};
  cv::Mat target(40, 60, CV_8U, cv::Scalar(0));
  target(cv::Rect(30, 0, 30, 40)).setTo(255);
  SynthesisParams p;
  p.guide_weights = {2.0f};
  const SynthesisResult res = synthesize(ex, {target}, {}, p);
  int wrong = 0;
  for (int y = 0; y < 40; ++y)
    for (int x = 0; x < 60; ++x) {
      const cv::Vec3i m = res.nnf.at<cv::Vec3i>(y, x);
      wrong += m[0] != (x >= 30 ? 1 : 0);
      ASSERT_GE(m[1], 0);
      ASSERT_LT(m[1], ex[m[0]].style.cols);
    }
  EXPECT_LE(wrong, 0.01 * target.total());
}

TEST(Synthesis, BlurrierAppearanceGuideLetsStillFramesChangeMore) {
  // Temporal control (paper 3.2): G_app = blurred style vs blurred previous frame. The target is still;
  // each frame has a new seed. The sharper G_app, the more each frame must repeat the previous one.
  const cv::Mat style = texture(56, 56, 11);
  cv::Mat shade_src(56, 56, CV_8U), shade_tgt(56, 56, CV_8U);
  for (int y = 0; y < 56; ++y)
    for (int x = 0; x < 56; ++x) {
      shade_src.at<uint8_t>(y, x) = static_cast<uint8_t>(x * 4);
      shade_tgt.at<uint8_t>(y, x) = static_cast<uint8_t>(y * 4);
    }
  SynthesisParams p;
  const cv::Mat first = synthesize({{style, {shade_src}}}, {shade_tgt}, {}, p).image;
  p.guide_weights = {2.0f, 1.0f};
  double previous_change = -1;
  for (double sigma : {1.0, 3.0, 6.0, 12.0}) {
    cv::Mat app_src, prev = first;
    cv::GaussianBlur(style, app_src, cv::Size(), sigma);
    double change = 0;
    for (int frame = 1; frame <= 2; ++frame) {
      cv::Mat app_tgt;
      cv::GaussianBlur(prev, app_tgt, cv::Size(), sigma);
      p.seed = frame;
      const cv::Mat next = synthesize({{style, {shade_src, app_src}}}, {shade_tgt, app_tgt}, {}, p).image;
      change += cv::norm(next, prev, cv::NORM_L1) / next.total() / 3;
      prev = next;
    }
    EXPECT_GT(change, previous_change) << "sigma " << sigma;
    previous_change = change;
  }
}

TEST(Synthesis, StartInPlaceKeepsAFlatGrainedSliverExactly) {
  // A thin sliver of flat paint with a fine grain, its target the same image: started in place the
  // synthesis keeps it byte for byte; a random start re-arranges the sliver's look-alike patches and their
  // vote averages the grain away (the rectified synthesis' thin thighs).
  const int h = 72, w = 72;
  std::mt19937 rng(5);
  std::normal_distribution<float> grain(0.f, 9.f);
  cv::Mat style(h, w, CV_8UC4, cv::Scalar(0, 0, 0, 0)), mask(h, w, CV_8U, cv::Scalar(0));
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      if (std::abs(x - y) <= 3 && x > 8 && x < w - 8) {
        mask.at<uint8_t>(y, x) = 255;
        const float g = grain(rng);
        style.at<cv::Vec4b>(y, x) = cv::Vec4b(cv::saturate_cast<uint8_t>(220 + g), cv::saturate_cast<uint8_t>(150 + g),
                                              cv::saturate_cast<uint8_t>(130 + g), 255);
      }
  cv::Mat app;
  cv::GaussianBlur(style, app, cv::Size(), 5.0);
  cv::cvtColor(app, app, cv::COLOR_BGRA2BGR);
  const SynthesisExemplar ex{style, {mask, app}};
  SynthesisParams p;
  p.guide_weights = {2.0f, 1.0f};
  p.search_vote_iters = 3;
  p.patchmatch_iters = 2;
  p.uniformity *= float(cv::countNonZero(mask)) / mask.total();  // as rectified synthesis scales it to the painted pixels
  cv::Mat inside;
  cv::erode(mask, inside, cv::Mat::ones(3, 3, CV_8U));
  auto off = [&](const cv::Mat& out) {  // mean |difference| inside the sliver, 8-bit units
    cv::Mat d;
    cv::absdiff(out, style, d);
    return cv::mean(d, inside)[0];
  };
  const double random_start = off(synthesize({ex}, {mask, app}, mask, p).image);
  p.start_in_place = true;
  const double in_place = off(synthesize({ex}, {mask, app}, mask, p).image);
  std::cout << "sliver, mean |off| inside (8-bit): random start " << random_start << ", in place " << in_place << "\n";
  EXPECT_EQ(in_place, 0.0);
  EXPECT_GT(random_start, 1.0);
  const SynthesisExemplar wider{cv::Mat(h, w + 2, CV_8UC4, cv::Scalar::all(0)),
                                {cv::Mat(h, w + 2, CV_8U, cv::Scalar(0)), cv::Mat(h, w + 2, CV_8UC3, cv::Scalar::all(0))}};
  std::string message = "no error";
  try {
    synthesize({wider}, {mask, app}, mask, p);
  } catch (const std::invalid_argument& e) {
    message = e.what();
  }
  EXPECT_NE(message.find("start_in_place"), std::string::npos) << message;
}

TEST(Synthesis, BadInputIsRejectedWithTheArgumentsName) {
  const cv::Mat style = texture(32, 32, 12), guide = ramp(32, 32);
  auto message = [&](const std::vector<SynthesisExemplar>& ex, const std::vector<cv::Mat>& tg, const cv::Mat& mask,
                     const SynthesisParams& p) -> std::string {
    try {
      synthesize(ex, tg, mask, p);
    } catch (const std::invalid_argument& e) {
      return e.what();
    }
    return "no error";
  };
  const SynthesisParams defaults;
  EXPECT_NE(message({{style, {ramp(30, 32)}}}, {guide}, {}, defaults).find("exemplars[0].guides[0]: size"), std::string::npos);
  EXPECT_NE(message({{style, {guide, guide}}}, {guide, ramp(31, 32)}, {}, defaults).find("target_guides[1]"), std::string::npos);
  EXPECT_NE(message({{style, {}}}, {}, {}, defaults).find("target_guides: at least one guide"), std::string::npos);
  SynthesisParams even;
  even.patch_size = 4;
  EXPECT_NE(message({{style, {guide}}}, {guide}, {}, even).find("patch_size"), std::string::npos);
  SynthesisParams tiny;
  tiny.patch_size = 1;
  EXPECT_NE(message({{style, {guide}}}, {guide}, {}, tiny).find("patch_size"), std::string::npos);
  EXPECT_NE(message({{style, {guide}}}, {guide}, cv::Mat(20, 32, CV_8U, cv::Scalar(255)), defaults).find("target_mask: size"),
            std::string::npos);
  EXPECT_NE(message({{style, {guide}}}, {cv::Mat(32, 32, CV_8U, cv::Scalar(0))}, {}, defaults).find("channels"),
            std::string::npos);
  SynthesisParams weights;
  weights.guide_weights = {1, 2};
  EXPECT_NE(message({{style, {guide}}}, {guide}, {}, weights).find("guide_weights"), std::string::npos);
  EXPECT_NE(message({}, {guide}, {}, defaults).find("exemplars"), std::string::npos);
  EXPECT_NE(message({{texture(8, 32, 1), {ramp(8, 32)}}}, {guide}, {}, defaults).find("smaller than"), std::string::npos);
}

TEST(Synthesis, EmptyMaskGivesAnEmptyImage) {
  const cv::Mat style = texture(32, 32, 13), guide = ramp(32, 32);
  const SynthesisResult res = synthesize({{style, {guide}}}, {guide}, cv::Mat(32, 32, CV_8U, cv::Scalar(0)), {});
  EXPECT_EQ(res.image.channels(), 4);
  EXPECT_EQ(cv::countNonZero(res.image.reshape(1)), 0);
}
