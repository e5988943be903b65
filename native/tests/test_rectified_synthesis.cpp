// Per-layer synthesis in the painted frame's orientation (rectified_synthesis.hpp).
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <iostream>

#include "lattice_fixture.hpp"
#include "test_support.hpp"
#include "toonsynth/rectified_synthesis.hpp"

namespace toonsynth {
namespace {

constexpr double kPi = 3.14159265358979323846;
const cv::Size kCanvas(160, 160);

struct Part {
  cv::Rect2d box;          // template rectangle
  Eigen::Vector2d pivot;   // the target turns the part about it
  double degrees;          // by this angle (counter-clockwise on screen)
};

// A striped torso (red dominates) and a thin dotted forearm across it (blue dominates), forearm on top.
const Part kParts[2] = {{{44, 30, 40, 100}, {64, 80}, 30}, {{20, 76, 120, 8}, {80, 80}, 45}};

cv::Vec4f paint(int part, double x, double y, double tint) {
  if (!kParts[part].box.contains({x, y})) return {0, 0, 0, 0};
  if (part == 0) {
    const float s = std::fmod(x, 8.0) < 4.0 ? 1.0f : 0.0f;
    return cv::Vec4f(float(tint * (0.55 + 0.4 * s)), float(tint * (0.15 + 0.1 * s)), 0.1f, 1.0f);
  }
  const float d = std::pow(std::fmod(x, 6.0) - 3.0, 2) + std::pow(std::fmod(y, 6.0) - 3.0, 2) < 3.0 ? 1.0f : 0.0f;
  return cv::Vec4f(0.1f, float(tint * (0.25 + 0.2 * d)), float(tint * (0.55 + 0.4 * d)), 1.0f);
}

// The part's painted layer: its paint at the template pixel centres (this is also the painted frame).
cv::Mat painted_layer(int part, double tint) {
  cv::Mat m(kCanvas, CV_32FC4);
  for (int r = 0; r < m.rows; ++r)
    for (int c = 0; c < m.cols; ++c) m.at<cv::Vec4f>(r, c) = paint(part, c + 0.5, r + 0.5, tint);
  return m;
}

Eigen::Matrix2d rotation(double degrees) {
  const double a = -degrees * kPi / 180;  // y down: counter-clockwise on screen
  Eigen::Matrix2d r;
  r << std::cos(a), -std::sin(a), std::sin(a), std::cos(a);
  return r;
}

Eigen::Vector2d turned(int part, const Eigen::Vector2d& p) {
  return rotation(kParts[part].degrees) * (p - kParts[part].pivot) + kParts[part].pivot;
}

// Bilinear premultiplied sample of a painted layer at a template point (centres at +0.5), zero outside.
cv::Vec4f bilinear(const cv::Mat& img, const Eigen::Vector2d& p) {
  const double fx = p.x() - 0.5, fy = p.y() - 0.5;
  const int j = int(std::floor(fx)), i = int(std::floor(fy));
  const double ax = fx - j, ay = fy - i;
  cv::Vec4f out(0, 0, 0, 0);
  for (int di = 0; di < 2; ++di)
    for (int dj = 0; dj < 2; ++dj) {
      const int r = i + di, c = j + dj;
      if (r < 0 || c < 0 || r >= img.rows || c >= img.cols) continue;
      const cv::Vec4f t = img.at<cv::Vec4f>(r, c);
      const float w = float((dj ? ax : 1 - ax) * (di ? ay : 1 - ay));
      out += cv::Vec4f(t[0] * t[3], t[1] * t[3], t[2] * t[3], t[3]) * w;
    }
  return out;
}

// The known answer: painted frame A's layers carried by each part's rotation, torso then forearm "over".
struct Answer {
  cv::Mat rgba;                // straight
  cv::Mat inside[2];           // CV_8U: pixels 2 px inside part l where it is on top
};

Answer known_answer(const cv::Mat (&layers)[2]) {
  Answer a;
  a.rgba = cv::Mat(kCanvas, CV_32FC4, cv::Scalar::all(0));
  for (int l = 0; l < 2; ++l) a.inside[l] = cv::Mat(kCanvas, CV_8U, cv::Scalar(0));
  for (int r = 0; r < kCanvas.height; ++r)
    for (int c = 0; c < kCanvas.width; ++c) {
      cv::Vec4f acc(0, 0, 0, 0);
      int top = -1;
      for (int l = 0; l < 2; ++l) {
        const Eigen::Vector2d x = rotation(-kParts[l].degrees) * (Eigen::Vector2d(c + 0.5, r + 0.5) - kParts[l].pivot) +
                                  kParts[l].pivot;
        const cv::Vec4f s = bilinear(layers[l], x);
        acc = s + acc * (1 - s[3]);
        const cv::Rect2d in(kParts[l].box.x + 2, kParts[l].box.y + 2, kParts[l].box.width - 4, kParts[l].box.height - 4);
        if (in.contains({x.x(), x.y()})) top = l;
        else if (s[3] > 0) top = -1;  // the part's outline covers what lies below
      }
      if (top >= 0) a.inside[top].at<uchar>(r, c) = 1;
      a.rgba.at<cv::Vec4f>(r, c) =
          acc[3] > 0 ? cv::Vec4f(acc[0] / acc[3], acc[1] / acc[3], acc[2] / acc[3], acc[3]) : cv::Vec4f(0, 0, 0, 0);
    }
  return a;
}

double laplacian_energy(const cv::Mat& rgba, const cv::Mat& inside) {
  double sum = 0;
  int n = 0;
  auto grey = [&](int r, int c) {
    const cv::Vec4f p = rgba.at<cv::Vec4f>(r, c);
    return 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2];
  };
  for (int r = 1; r + 1 < rgba.rows; ++r)
    for (int c = 1; c + 1 < rgba.cols; ++c)
      if (inside.at<uchar>(r, c)) {
        const double lap = grey(r - 1, c) + grey(r + 1, c) + grey(r, c - 1) + grey(r, c + 1) - 4 * grey(r, c);
        sum += lap * lap;
        ++n;
      }
  return sum / n;
}

struct Case {
  std::unique_ptr<PuppetPoser> poser;
  VotedFrames vote;
  Points target_joints{4, 2};
  GuideOptions options;
  cv::Mat frame_a[2], frame_b[2];
  Case() {
    Points template_joints(4, 2);
    template_joints << 64, 45, 64, 115, 30, 80, 130, 80;
    std::vector<PuppetLayer> layers;
    for (int l = 0; l < 2; ++l) {
      const cv::Rect2d& b = kParts[l].box;
      const double h = l == 0 ? 10 : 4;
      const testing::Lattice m = testing::lattice(int(std::ceil((b.width + 4) / h)), int(std::ceil((b.height + 4) / h)), h,
                                                  {b.x - 2, b.y - 2});
      layers.push_back({m.v, m.t, {{2 * l, template_joints.row(2 * l).transpose()}, {2 * l + 1, template_joints.row(2 * l + 1).transpose()}},
                        painted_layer(l, 1.0), cv::Mat()});
    }
    poser = std::make_unique<PuppetPoser>(layers, std::vector<Junction>{}, template_joints, std::vector<int>{-1, 0, -1, 2});
    // Two painted frames at the template pose: A as the template, B painted afresh darker; the vote favours A.
    vote.weights = {0.7, 0.3};
    vote.source_joints = {template_joints, template_joints};
    vote.exemplars.resize(2);
    for (int l = 0; l < 2; ++l) {
      const cv::Rect crop(cv::Point(0, 0), kCanvas);
      vote.crops.push_back(crop);
      vote.meshes.push_back({layers[l].rest, layers[l].rest});
      const cv::Mat zero(crop.size(), CV_32FC2, cv::Scalar::all(0));
      vote.residuals.push_back({zero, zero});
      frame_a[l] = painted_layer(l, 1.0);
      vote.exemplars[l].push_back(exemplar_layer(layers[l], frame_a[l], cv::Mat(), layers[l].rest, crop));
      frame_b[l] = painted_layer(l, 0.8);
      vote.exemplars[l].push_back(exemplar_layer(layers[l], frame_b[l], cv::Mat(), layers[l].rest, crop));
    }
    for (int j = 0; j < 4; ++j) target_joints.row(j) = turned(j / 2, template_joints.row(j).transpose()).transpose();
    options.size = kCanvas;
    options.draw_order = {0, 1};
  }
  RectifiedSynthesisResult run(uint64_t seed = 0, double sigma_space = kAppearanceSigmaSpace) const {
    GuideOptions o = options;
    o.sigma_space = sigma_space;
    const TargetGuides g = target_guides(*poser, vote, target_joints, o);
    SynthesisParams p;
    p.guide_weights = {2.0f, 1.0f};
    p.seed = seed;
    return synthesize_rectified(*poser, vote, g, o, p);
  }
};

TEST(RectifiedSynthesis, TurnedPartsKeepTheirPaintAndStayOnTheirPart) {
  const Case c;
  // One seed whose draw takes painted frame A's paint and one that takes B's (vote 0.7 / 0.3): each against
  // the answer of the frame it drew, both layers from the same frame (one draw per target frame).
  for (int want = 0; want < 2; ++want) {
    RectifiedSynthesisResult r;
    uint64_t seed = 0;
    for (; seed < 20; ++seed)
      if ((r = c.run(seed)).rectified_frame[0] == want) break;
    ASSERT_LT(seed, 20u) << "no seed of 20 drew frame " << want;
    EXPECT_EQ(r.rectified_frame, (std::vector<int>{want, want}));
    const Answer answer = known_answer(want == 0 ? c.frame_a : c.frame_b);
    cv::Mat out;
    r.image.convertTo(out, CV_32F, 1.0 / 255.0);
    const char* names[2] = {"torso 30 deg", "forearm 45 deg"};
    for (int l = 0; l < 2; ++l) {
      double sq = 0;
      cv::Vec3d mean_out(0, 0, 0), mean_answer(0, 0, 0);
      int n = 0, leaked = 0, labelled = 0;
      for (int y = 0; y < kCanvas.height; ++y)
        for (int x = 0; x < kCanvas.width; ++x) {
          if (!answer.inside[l].at<uchar>(y, x)) continue;
          const cv::Vec4f o = out.at<cv::Vec4f>(y, x), t = answer.rgba.at<cv::Vec4f>(y, x);
          for (int ch = 0; ch < 3; ++ch) {
            sq += (o[ch] - t[ch]) * (o[ch] - t[ch]);
            mean_out[ch] += o[ch], mean_answer[ch] += t[ch];
          }
          // The torso's paint is red over blue everywhere, the forearm's blue over red.
          leaked += l == 0 ? o[2] > o[0] : o[0] > o[2];
          labelled += r.labels.at<int>(y, x) == label_id(l, 0);
          ++n;
        }
      const double psnr = 10 * std::log10(1.0 / (sq / (3.0 * n)));
      const double detail = laplacian_energy(out, answer.inside[l]) / laplacian_energy(answer.rgba, answer.inside[l]);
      const double mean_error = cv::norm(mean_out - mean_answer, cv::NORM_INF) / n;
      std::cout << "[ frame " << want << ", " << names[l] << " ] " << n << " px: PSNR " << psnr << " dB against the turned painted frame, detail "
                << detail << " of its, mean colour off by " << mean_error << ", leakage " << 100.0 * leaked / n
                << " %, own label " << 100.0 * labelled / n << " %\n";
      EXPECT_GT(n, l == 0 ? 2000 : 300);
      // The torso's wide stripes come back in place; the forearm's 6 px dots may come back shifted by a
      // dot (the blurred G_app does not pin their phase, measured 19.6 dB), so only their palette is checked.
      if (l == 0) {
        EXPECT_GE(psnr, 35.0);
      }
      EXPECT_LE(mean_error, 0.03);
      EXPECT_GE(detail, 0.9);
      EXPECT_LE(detail, 1.1);
      EXPECT_LE(double(leaked) / n, 0.01);
      EXPECT_GE(double(labelled) / n, 0.99);
    }
  }
}

TEST(RectifiedSynthesis, SameSeedSameBytesOnOneAndTwoThreads) {
  const Case c;
  const RectifiedSynthesisResult one = testing::on_threads(1, [&] { return c.run(7); });
  const RectifiedSynthesisResult two = testing::on_threads(2, [&] { return c.run(7); });
  ASSERT_EQ(one.image.size(), two.image.size());
  EXPECT_EQ(cv::norm(one.image, two.image, cv::NORM_INF), 0.0);
  EXPECT_EQ(cv::norm(one.labels, two.labels, cv::NORM_INF), 0.0);
  EXPECT_GT(cv::norm(one.image, c.run(8).image, cv::NORM_L1), 0.0);  // the seed is used
}

TEST(RectifiedSynthesis, PaintFrameIsDrawnWithTheVotesOddsFlattenedBySmoothing) {
  const std::vector<double> w = {0.7, 0.3};
  const std::vector<bool> both = {true, true};
  // sigma_space 5 (the default): the vote's own odds, frames in index order over [0, 1)
  EXPECT_EQ(draw_paint_frame(w, both, 5.0, 0.69), 0);
  EXPECT_EQ(draw_paint_frame(w, both, 5.0, 0.71), 1);
  // 10: odds 0.7^0.5 : 0.3^0.5, frame 0 up to 0.6044
  EXPECT_EQ(draw_paint_frame(w, both, 10.0, 0.600), 0);
  EXPECT_EQ(draw_paint_frame(w, both, 10.0, 0.609), 1);
  // very smooth: every voted frame alike; 0: always the heaviest; 1: 0.7^5 : 0.3^5, frame 0 up to 0.9857
  EXPECT_EQ(draw_paint_frame(w, both, 1e9, 0.49), 0);
  EXPECT_EQ(draw_paint_frame(w, both, 1e9, 0.51), 1);
  EXPECT_EQ(draw_paint_frame(w, both, 0.0, 0.999), 0);
  EXPECT_EQ(draw_paint_frame(w, both, 1.0, 0.985), 0);
  EXPECT_EQ(draw_paint_frame(w, both, 1.0, 0.986), 1);
  EXPECT_EQ(draw_paint_frame({0.3, 0.7}, both, 0.0, 0.0), 1);
  // only frames that painted the layer and have weight count
  EXPECT_EQ(draw_paint_frame(w, {false, true}, 5.0, 0.0), 1);
  EXPECT_EQ(draw_paint_frame({0.0, 1.0}, both, 5.0, 0.0), 1);
  EXPECT_EQ(draw_paint_frame(w, {false, false}, 5.0, 0.5), -1);
  // through the synthesis: smoothing 0 keeps frame A's paint whatever the seed
  const Case c;
  for (uint64_t seed : {0, 1, 2, 3, 4, 5}) EXPECT_EQ(c.run(seed, 0.0).rectified_frame, (std::vector<int>{0, 0}));
}

TEST(RectifiedSynthesis, BadInputIsAClearError) {
  Case c;
  const TargetGuides g = target_guides(*c.poser, c.vote, c.target_joints, c.options);
  VotedFrames no_painted = c.vote;
  no_painted.exemplars.clear();
  EXPECT_NE(testing::error_message([&] { synthesize_rectified(*c.poser, no_painted, g, c.options, {}); }).find("vote.exemplars"),
            std::string::npos);
  VotedFrames no_crops = c.vote;
  no_crops.crops.clear();
  EXPECT_NE(testing::error_message([&] { synthesize_rectified(*c.poser, no_crops, g, c.options, {}); }).find("vote.crops"),
            std::string::npos);
  TargetGuides other = g;
  other.posed.pop_back();
  EXPECT_NE(testing::error_message([&] { synthesize_rectified(*c.poser, c.vote, other, c.options, {}); }).find("guides"),
            std::string::npos);
}

}  // namespace
}  // namespace toonsynth
