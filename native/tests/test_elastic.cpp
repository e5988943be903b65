#include <gtest/gtest.h>


#include <fstream>

#include <opencv2/imgproc.hpp>

#include "elastic_synthetic.hpp"
#include "test_support.hpp"
#include "toonsynth/elastic.hpp"
#include "toonsynth/image_io.hpp"

using namespace toonsynth::elastic;
namespace syn = toonsynth::elastic::synthetic;

namespace {

cv::Mat random_image(int rows, int cols, int type, unsigned seed) {
  cv::Mat m(rows, cols, type);
  cv::theRNG().state = seed;
  cv::randu(m, 0, 255);
  return m;
}

// A smooth colour image, so bilinear interpolation by two implementations agrees closely.
cv::Mat smooth_image(int rows, int cols) {
  cv::Mat m(rows, cols, CV_8UC3);
  for (int i = 0; i < rows; ++i)
    for (int j = 0; j < cols; ++j)
      m.at<cv::Vec3b>(i, j) = cv::Vec3b(static_cast<uchar>(128 + 100 * std::sin(j * 0.1)),
                                        static_cast<uchar>(128 + 100 * std::cos(i * 0.13)),
                                        static_cast<uchar>((i + 2 * j) % 256 / 4 + 60));
  return m;
}

double max_abs(const cv::Mat& f) {
  double lo, hi;
  cv::minMaxLoc(f.reshape(1), &lo, &hi);
  return std::max(-lo, hi);
}

template <typename F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

}  // namespace

TEST(ElasticRectify, IdentityMapIsExact) {
  for (int type : {CV_8UC4, CV_8UC3, CV_16UC2, CV_32FC4}) {
    const cv::Mat frame = random_image(37, 53, type, 7);
    const cv::Mat out = rectify(frame, identity_map(37, 53));
    ASSERT_EQ(out.type(), frame.type());
    EXPECT_EQ(cv::norm(out, frame, cv::NORM_INF), 0) << "type " << type;
  }
}

TEST(ElasticRectify, CropOfIdentityMapCutsTheFrame) {
  const cv::Mat frame = random_image(40, 50, CV_8UC4, 3);
  const cv::Mat out = rectify(frame, identity_map(10, 20, 15, 5));
  EXPECT_EQ(cv::norm(out, frame(cv::Rect(15, 5, 20, 10)), cv::NORM_INF), 0);
}

TEST(ElasticRectify, AffineMapMatchesWarpAffine) {
  const cv::Mat frame = smooth_image(120, 140);
  const double a = 0.93, b = 0.21, c = -0.18, d = 1.05, tx = 11.3, ty = -4.6;  // frame = A p + t
  cv::Mat map(100, 110, CV_32FC2);
  for (int i = 0; i < map.rows; ++i)
    for (int j = 0; j < map.cols; ++j) {
      const double x = j + 0.5, y = i + 0.5;
      map.at<cv::Vec2f>(i, j) = cv::Vec2f(static_cast<float>(a * x + b * y + tx), static_cast<float>(c * x + d * y + ty));
    }
  // Array-index form of the same map for OpenCV: src = A dst + (A (0.5, 0.5) + t - (0.5, 0.5)).
  const cv::Matx23d m(a, b, tx + 0.5 * (a + b) - 0.5, c, d, ty + 0.5 * (c + d) - 0.5);
  cv::Mat expected;
  cv::warpAffine(frame, expected, m, map.size(), cv::INTER_LINEAR | cv::WARP_INVERSE_MAP);
  const cv::Mat out = rectify(frame, map);
  double worst = 0;
  int compared = 0;
  for (int i = 0; i < map.rows; ++i)
    for (int j = 0; j < map.cols; ++j) {
      const cv::Vec2f p = map.at<cv::Vec2f>(i, j);
      if (p[0] < 1 || p[1] < 1 || p[0] > frame.cols - 1 || p[1] > frame.rows - 1) continue;  // border
      worst = std::max(worst, cv::norm(cv::Vec3d(out.at<cv::Vec3b>(i, j)) - cv::Vec3d(expected.at<cv::Vec3b>(i, j)),
                                       cv::NORM_INF));
      ++compared;
    }
  EXPECT_GT(compared, 5000);
  EXPECT_LE(worst, 2.0);  // OpenCV quantises bilinear weights to 1/32
}

TEST(ElasticRectify, InvalidOrOutsideMapIsTransparent) {
  const cv::Mat frame(20, 20, CV_8UC4, cv::Scalar(10, 20, 30, 255));
  cv::Mat map = identity_map(20, 20);
  map.row(3).setTo(cv::Scalar(std::nanf(""), std::nanf("")));
  map.at<cv::Vec2f>(5, 5) = cv::Vec2f(-3, 4);   // left of the frame
  map.at<cv::Vec2f>(6, 6) = cv::Vec2f(10, 25);  // below it
  const cv::Mat out = rectify(frame, map);
  EXPECT_EQ(cv::countNonZero(out.reshape(1).row(3)), 0);
  EXPECT_EQ(out.at<cv::Vec4b>(5, 5), cv::Vec4b(0, 0, 0, 0));
  EXPECT_EQ(out.at<cv::Vec4b>(6, 6), cv::Vec4b(0, 0, 0, 0));
  EXPECT_EQ(out.at<cv::Vec4b>(7, 7), cv::Vec4b(10, 20, 30, 255));
}

TEST(ElasticRectify, ColourIsNotDarkenedByTransparentNeighbours) {
  cv::Mat frame(4, 4, CV_8UC4, cv::Scalar(0, 0, 0, 0));
  frame.colRange(0, 2).setTo(cv::Scalar(200, 100, 50, 255));
  cv::Mat map = identity_map(4, 4);
  map.at<cv::Vec2f>(1, 1) = cv::Vec2f(2.0f, 1.5f);  // half way between an opaque and a clear pixel
  const cv::Vec4b v = rectify(frame, map).at<cv::Vec4b>(1, 1);
  EXPECT_EQ(v, cv::Vec4b(200, 100, 50, 128));
}

TEST(ElasticRectify, NearestKeepsLabelValues) {
  cv::Mat labels(30, 30, CV_32S, cv::Scalar(0));
  labels(cv::Rect(5, 5, 10, 10)).setTo(3);
  labels(cv::Rect(12, 12, 10, 10)).setTo(7);
  cv::Mat map = identity_map(30, 30);
  map += cv::Scalar(0.4, -0.3);
  const cv::Mat out = rectify(labels, map, Interp::Nearest);
  EXPECT_EQ(cv::norm(out, labels, cv::NORM_INF), 0);  // a shift under half a pixel keeps every label
  map += cv::Scalar(2, 0);
  const cv::Mat shifted = rectify(labels, map, Interp::Nearest);
  EXPECT_EQ(shifted.at<int>(7, 4), 3);  // now reads two pixels to the right
  EXPECT_EQ(shifted.at<int>(13, 10), 7);
}

TEST(ElasticCompose, ZeroFieldKeepsTheMapAndShiftsAddUp) {
  cv::Mat map = identity_map(30, 40, 100, 200);
  EXPECT_EQ(cv::norm(compose(map, cv::Mat::zeros(30, 40, CV_32FC2)), map, cv::NORM_INF), 0);
  const cv::Mat shifted = compose(map, cv::Mat(30, 40, CV_32FC2, cv::Scalar(1.25, -2.5)));
  EXPECT_NEAR(shifted.at<cv::Vec2f>(10, 10)[0], 100 + 10.5 + 1.25, 1e-4);
  EXPECT_NEAR(shifted.at<cv::Vec2f>(10, 10)[1], 200 + 10.5 - 2.5, 1e-4);
  map.at<cv::Vec2f>(5, 5) = cv::Vec2f(std::nanf(""), std::nanf(""));
  EXPECT_TRUE(std::isnan(compose(map, cv::Mat::zeros(30, 40, CV_32FC2)).at<cv::Vec2f>(5, 5)[0]));
}

TEST(ElasticResidual, SameMaskGivesZeroField) {
  const syn::Case c = syn::make_case(160, 5, 1);
  const cv::Mat u = residual_field(c.template_mask, c.template_mask);
  EXPECT_LT(max_abs(u), 0.1);
}

TEST(ElasticResidual, RecoversSmoothWarpAt320) {
  double total = 0;
  for (unsigned seed = 1; seed <= 3; ++seed) {
    const syn::Case c = syn::make_case(320, 5, seed);
    const cv::Mat u = residual_field(c.template_mask, c.rectified_mask);
    const double epe = syn::mean_epe(u, c.truth, c.template_mask);
    const double before = syn::mean_epe(cv::Mat::zeros(u.size(), CV_32FC2), c.truth, c.template_mask);
    std::printf("320^2 seed %u: mean EPE %.3f px (no residual: %.3f px)\n", seed, epe, before);
    EXPECT_LT(epe, 0.8);
    total += epe;
  }
  EXPECT_LT(total / 3, 0.6);
}

TEST(ElasticResidual, AntiAliasedMasksGiveSubPixelBoundaries) {
  double binary = 0, antialiased = 0;
  for (unsigned seed = 1; seed <= 2; ++seed) {
    const syn::Case b = syn::make_case(320, 5, seed), a = syn::make_case(320, 5, seed, 0.2, true);
    binary += syn::mean_epe(residual_field(b.template_mask, b.rectified_mask), b.truth, b.template_mask) / 2;
    antialiased += syn::mean_epe(residual_field(a.template_mask, a.rectified_mask), a.truth, a.template_mask) / 2;
  }
  std::printf("320^2 seeds 1-2: mean EPE binary %.3f px, anti-aliased %.3f px\n", binary, antialiased);
  EXPECT_LT(antialiased, binary);
}

TEST(ElasticResidual, RecoversSmoothWarpAt1024) {
  const syn::Case c = syn::make_case(1024, 5, 2, 0.2, true);
  const cv::Mat u = residual_field(c.template_mask, c.rectified_mask);
  const double epe = syn::mean_epe(u, c.truth, c.template_mask);
  std::printf("1024^2 seed 2: mean EPE %.3f px (no residual: %.3f px)\n", epe,
              syn::mean_epe(cv::Mat::zeros(u.size(), CV_32FC2), c.truth, c.template_mask));
  EXPECT_LT(epe, 0.6);
}

TEST(ElasticResidual, FieldIsZeroOutsideTheDilatedMask) {
  const syn::Case c = syn::make_case(200, 5, 4);
  ResidualParams p;
  p.field_margin = 3;
  const cv::Mat u = residual_field(c.template_mask, c.rectified_mask, p);
  cv::Mat far;
  cv::dilate(c.template_mask, far, cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(9, 9)));
  cv::Mat outside = cv::Mat::zeros(u.size(), CV_32FC2);
  u.copyTo(outside, far == 0);
  EXPECT_EQ(max_abs(outside), 0);
  EXPECT_GT(max_abs(u), 1);
}

TEST(ElasticResidual, SubLabelMovesWithTheWarp) {
  const syn::Case c = syn::make_case(320, 5, 3);
  const cv::Mat u = residual_field(c.template_mask, c.rectified_mask, {}, c.template_labels, c.rectified_labels);
  // Pull the frame's eye back through x + u(x): it must land on the template's eye.
  const cv::Mat pulled = rectify(c.rectified_labels, compose(identity_map(320, 320), u), Interp::Nearest);
  const cv::Mat eye = c.template_labels > 0, pulled_eye = pulled > 0;
  const double iou = static_cast<double>(cv::countNonZero(eye & pulled_eye)) / cv::countNonZero(eye | pulled_eye);
  const double before = static_cast<double>(cv::countNonZero(eye & (c.rectified_labels > 0))) /
                        cv::countNonZero(eye | (c.rectified_labels > 0));
  const double epe = syn::mean_epe(u, c.truth, eye);
  std::printf("eye: IoU %.3f (no residual %.3f), EPE in the eye %.3f px\n", iou, before, epe);
  EXPECT_GT(iou, 0.9);
  EXPECT_GT(iou, before + 0.1);
  EXPECT_LT(epe, 0.5);
}

TEST(ElasticResidual, HiddenPartOfTheFrameLayerDoesNotDragTheField) {
  // The frame layer lacks its top (occluded, not completed): away from the hole the field stays right.
  for (unsigned seed = 1; seed <= 2; ++seed) {
    const syn::Case c = syn::make_case(320, 5, seed);
    const cv::Rect box = cv::boundingRect(c.rectified_mask);
    const cv::Rect hole(box.x + box.width / 2 - 40, box.y, 80, 50);
    cv::Mat occluded = c.rectified_mask.clone(), away = c.template_mask.clone();
    occluded(hole).setTo(0);
    away(cv::Rect(hole.x - 30, hole.y - 30, hole.width + 60, hole.height + 60) & cv::Rect(0, 0, 320, 320)).setTo(0);
    ResidualParams least_squares;
    least_squares.robust = 1e9;
    const double robust = syn::mean_epe(residual_field(c.template_mask, occluded), c.truth, away);
    const double plain = syn::mean_epe(residual_field(c.template_mask, occluded, least_squares), c.truth, away);
    std::printf("seed %u, top of the frame layer hidden: EPE away from the hole %.3f px (least squares %.3f)\n",
                seed, robust, plain);
    EXPECT_LT(robust, 0.5);
    EXPECT_LT(robust, plain);
  }
}

TEST(ElasticResidual, WhatTheFrameHidesFollowsTheSeenPart) {
  // The frame layer cut where a layer in front covers its right third: residual_batch fills those pixels
  // as the template has them (the cut line is no outline) and marks them unseen. The field there must
  // follow the seen part's, not stay at the filled pixels' zero. Oracle: the generator's field.
  for (unsigned seed = 1; seed <= 2; ++seed) {
    const syn::Case c = syn::make_case(320, 5, seed);
    const cv::Rect box = cv::boundingRect(c.template_mask);
    const cv::Rect covered(box.x + 2 * box.width / 3, 0, 320 - box.x - 2 * box.width / 3, 320);
    cv::Mat filled = c.rectified_mask.clone(), unseen = cv::Mat::zeros(320, 320, CV_32F), hidden = cv::Mat::zeros(320, 320, CV_8U);
    c.template_mask(covered).copyTo(filled(covered));
    unseen(covered).setTo(1.0f);
    c.template_mask(covered).copyTo(hidden(covered));
    const cv::Mat u_seen = residual_field(c.template_mask, filled, {}, {}, {}, {}, {}, unseen);
    const cv::Mat u_filled = residual_field(c.template_mask, filled);
    const double hidden_seen = syn::mean_epe(u_seen, c.truth, hidden), hidden_filled = syn::mean_epe(u_filled, c.truth, hidden);
    std::printf("seed %u, right third hidden: EPE there %.3f px (matched as filled %.3f), no residual %.3f\n", seed,
                hidden_seen, hidden_filled, syn::mean_epe(cv::Mat::zeros(320, 320, CV_32FC2), c.truth, hidden));
    // 1.18 and 0.94 px; matched as filled 2.09 and 2.24 px, about as far off as no residual at all
    EXPECT_LT(hidden_seen, 0.75 * hidden_filled);
  }
  EXPECT_NE(error_of([] {
              const syn::Case c = syn::make_case(64, 2, 1);
              residual_field(c.template_mask, c.rectified_mask, {}, {}, {}, {}, {}, cv::Mat::zeros(10, 10, CV_32F));
            }).find("unseen"),
            std::string::npos);
}

TEST(ElasticResidual, DeterministicOutput) {
  const syn::Case c = syn::make_case(160, 5, 5);
  const cv::Mat a = residual_field(c.template_mask, c.rectified_mask);
  const cv::Mat b = residual_field(c.template_mask, c.rectified_mask);
  EXPECT_EQ(cv::norm(a, b, cv::NORM_INF), 0);
}

TEST(ElasticBadInput, ClearErrors) {
  const cv::Mat frame(10, 10, CV_8UC4, cv::Scalar::all(255));
  EXPECT_NE(error_of([&] { rectify(frame, cv::Mat(10, 10, CV_32FC3)); }).find("map: expected an H x W x 2 float32"),
            std::string::npos);
  EXPECT_NE(error_of([&] { rectify(frame, cv::Mat(10, 10, CV_64FC2)); }).find("map:"), std::string::npos);
  EXPECT_NE(error_of([&] { rectify(cv::Mat(), identity_map(10, 10)); }).find("frame_layer: is empty"),
            std::string::npos);
  const cv::Mat mask(10, 10, CV_8U, cv::Scalar(255)), empty(10, 10, CV_8U, cv::Scalar(0));
  EXPECT_NE(error_of([&] { residual_field(empty, mask); }).find("template_mask: is empty"), std::string::npos);
  EXPECT_NE(error_of([&] { residual_field(mask, empty); }).find("rectified_mask: is empty"), std::string::npos);
  EXPECT_NE(error_of([&] { residual_field(mask, cv::Mat(12, 10, CV_8U, cv::Scalar(255))); })
                .find("rectified_mask: size 12 x 10 does not match template_mask 10 x 10"),
            std::string::npos);
  EXPECT_NE(error_of([&] { residual_field(mask, mask, {}, mask); }).find("rectified_labels"), std::string::npos);
  EXPECT_NE(error_of([&] { residual_field(cv::Mat(10, 10, CV_8UC3), mask); }).find("template_mask: expected a single"),
            std::string::npos);
  EXPECT_NE(error_of([&] { compose(identity_map(10, 10), cv::Mat::zeros(9, 10, CV_32FC2)); }).find("field: size"),
            std::string::npos);
  ResidualParams bad_params;
  bad_params.cells = 0;
  EXPECT_NE(error_of([&] { residual_field(mask, mask, bad_params); }).find("params:"), std::string::npos);
  bad_params = {};
  bad_params.levels = 40;
  EXPECT_NE(error_of([&] { residual_field(mask, mask, bad_params); }).find("params:"), std::string::npos);
}

namespace {
// Layer l of a synthetic puppet frame: the rectified case placed at an integer offset in a bigger frame,
// with a map D = template pixel + offset, so rectify(frame, D) reproduces the case's rectified layer.
LayerInput batch_layer(const syn::Case& c, cv::Point offset, cv::Size frame_size) {
  LayerInput in;
  in.template_mask = c.template_mask;
  in.map = identity_map(c.template_mask.rows, c.template_mask.cols, offset.x, offset.y);
  cv::Mat layer;  // the coarse registration only covers the layer
  cv::dilate(c.template_mask, layer, cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(17, 17)));
  in.map.setTo(cv::Scalar(std::nanf(""), std::nanf("")), layer == 0);
  in.frame_layer = cv::Mat::zeros(frame_size, CV_8UC4);
  const cv::Rect at(offset, c.rectified_mask.size());
  cv::Mat colour(c.rectified_mask.size(), CV_8UC4, cv::Scalar(90, 160, 220, 0));
  cv::insertChannel(c.rectified_mask, colour, 3);
  colour.copyTo(in.frame_layer(at));
  return in;
}
}  // namespace

TEST(ElasticBatch, RegistersLayersOnCropsInParallel) {
  const syn::Case a = syn::make_case(240, 5, 6), b = syn::make_case(240, 4, 7);
  std::vector<LayerInput> layers = {batch_layer(a, {30, 20}, {400, 300}), batch_layer(b, {100, 50}, {400, 300})};
  int reports = 0;
  toonsynth::Progress progress([&](double) { ++reports; }, nullptr);
  const auto results = residual_batch(layers, {}, 16, progress);
  ASSERT_EQ(results.size(), 2u);
  EXPECT_GT(reports, 0);
  const syn::Case* cases[2] = {&a, &b};
  for (int l = 0; l < 2; ++l) {
    const LayerResidual& r = results[l];
    const cv::Rect box = cv::boundingRect(cases[l]->template_mask);
    EXPECT_EQ(r.crop & box, box);
    EXPECT_LT(r.crop.width, 240);  // cropped, not the full layer image
    const cv::Mat mask = cases[l]->template_mask(r.crop), truth = cases[l]->truth(r.crop);
    const double epe = syn::mean_epe(r.field, truth, mask);
    EXPECT_LT(epe, 0.8) << "layer " << l;
    // The texture, pulled back through the composed map, covers the template layer.
    cv::Mat alpha;
    cv::extractChannel(r.texture, alpha, 3);
    const cv::Mat in = alpha >= 128;
    const double iou = static_cast<double>(cv::countNonZero(in & mask)) / cv::countNonZero(in | mask);
    EXPECT_GT(iou, 0.97) << "layer " << l;
    EXPECT_EQ(r.map.size(), r.crop.size());
  }
  // The same bytes whatever the thread count.
  const auto again = toonsynth::testing::on_threads(1, [&] { return residual_batch(layers); });
  for (int l = 0; l < 2; ++l) {
    EXPECT_EQ(cv::norm(again[l].map, results[l].map, cv::NORM_INF), 0);
    EXPECT_EQ(cv::norm(again[l].texture, results[l].texture, cv::NORM_INF), 0);
  }
}

TEST(ElasticBatch, ACroppedMapGivesTheSameResults) {
  const syn::Case a = syn::make_case(240, 5, 6);
  std::vector<LayerInput> layers = {batch_layer(a, {30, 20}, {400, 300})};
  const auto full = residual_batch(layers);
  const cv::Rect crop = layer_crop(a.template_mask, 16);
  ASSERT_LT(crop.width, 240);
  // The map over a rectangle holding the layer's crop, with its origin: the same bytes come out.
  const cv::Rect held = cv::Rect(crop.x - 3, crop.y - 1, crop.width + 5, crop.height + 2) & cv::Rect(0, 0, 240, 240);
  ASSERT_GT(held.x, 0);
  layers[0].map = layers[0].map(held).clone();
  layers[0].map_origin = held.tl();
  const auto cropped = residual_batch(layers);
  EXPECT_EQ(cropped[0].crop, full[0].crop);
  EXPECT_EQ(cv::norm(cropped[0].field, full[0].field, cv::NORM_INF), 0);
  EXPECT_EQ(cv::norm(cropped[0].texture, full[0].texture, cv::NORM_INF), 0);
  // A map that misses part of the crop, or leaves the canvas, is named.
  const cv::Rect short_of(crop.x + 1, crop.y, crop.width - 1, crop.height);  // misses the crop's first column
  layers[0].map = layers[0].map(short_of - held.tl()).clone();
  layers[0].map_origin = short_of.tl();
  EXPECT_NE(error_of([&] { residual_batch(layers); }).find("layers[0].map: covers template pixels"), std::string::npos);
  layers[0].map_origin = cv::Point(-1, 0);
  EXPECT_NE(error_of([&] { residual_batch(layers); }).find("layers[0].template_mask: size 240 x 240 does not hold the map"),
            std::string::npos);
}

TEST(ElasticBatch, ErrorsNameTheLayer) {
  const syn::Case a = syn::make_case(120, 3, 8);
  std::vector<LayerInput> layers = {batch_layer(a, {0, 0}, {120, 120}), batch_layer(a, {0, 0}, {120, 120})};
  layers[1].frame_layer = cv::Mat::zeros(120, 120, CV_8UC3);
  EXPECT_NE(error_of([&] { residual_batch(layers); }).find("layers[1].frame_layer: expected an image with alpha"),
            std::string::npos);
  layers[1] = batch_layer(a, {0, 0}, {120, 120});
  layers[1].frame_layer.setTo(cv::Scalar::all(0));
  EXPECT_NE(error_of([&] { residual_batch(layers); }).find("layers[1].rectified_mask: is empty"), std::string::npos);
  layers[1] = batch_layer(a, {0, 0}, {120, 120});
  layers[1].template_mask = cv::Mat::zeros(100, 120, CV_8U);
  EXPECT_NE(error_of([&] { residual_batch(layers); }).find("layers[1].template_mask: size"), std::string::npos);
}

TEST(ElasticBatch, LayerCropIsMaskBoxPlusMargin) {
  for (int type : {CV_8U, CV_16U, CV_32F}) {
    cv::Mat mask = cv::Mat::zeros(100, 120, type);
    mask(cv::Rect(30, 40, 10, 5)).setTo(type == CV_32F ? 1.0 : type == CV_16U ? 65535 : 255);
    EXPECT_EQ(layer_crop(mask, 5), cv::Rect(25, 35, 20, 15));
    EXPECT_EQ(layer_crop(mask, 50), cv::Rect(0, 0, 90, 95));  // clipped to the image
  }
  EXPECT_TRUE(layer_crop(cv::Mat::zeros(100, 120, CV_8U), 5).empty());
}

TEST(ElasticRealArtwork, PepperPartsUnderAKnownWarp) {
  // Painted, anti-aliased cut-out parts (../shared/data, skipped without it), each warped by a smooth
  // known field of up to 5 px: rectified(y) = part(y + g(y)), so template(x) = rectified(x + u(x)).
  const std::string dir = std::string(__FILE__).substr(0, std::string(__FILE__).rfind("/native/")) +
                          "/../shared/data/style/pepper_puppet/";
  const char* parts[] = {"pepper_torso", "pepper_upperarm", "pepper_arm", "pepper_leg_top", "pepper_leg_bottom", "pepper_boot"};
  if (!std::ifstream(dir + "pepper_torso.png")) GTEST_SKIP() << "no " << dir;
  double total = 0;
  unsigned seed = 40;
  for (const char* part : parts) {
    cv::Mat alpha;
    cv::extractChannel(toonsynth::read_image(dir + part + ".png"), alpha, 3);
    cv::copyMakeBorder(alpha, alpha, 16, 16, 16, 16, cv::BORDER_CONSTANT, 0);
    const syn::Warp w = syn::random_warp(std::max(alpha.rows, alpha.cols), 5, 0.2, seed++);
    cv::Mat map_x(alpha.size(), CV_32F), map_y(alpha.size(), CV_32F), truth(alpha.size(), CV_32FC2, cv::Scalar(0, 0));
    for (int i = 0; i < alpha.rows; ++i)
      for (int j = 0; j < alpha.cols; ++j) {
        const cv::Vec2d g = w.at(j + 0.5, i + 0.5);
        map_x.at<float>(i, j) = static_cast<float>(j + g[0]);
        map_y.at<float>(i, j) = static_cast<float>(i + g[1]);
        if (alpha.at<uchar>(i, j) < 128) continue;
        cv::Vec2d u(0, 0);
        for (int it = 0; it < 12; ++it) u = -w.at(j + 0.5 + u[0], i + 0.5 + u[1]);
        truth.at<cv::Vec2f>(i, j) = cv::Vec2f(static_cast<float>(u[0]), static_cast<float>(u[1]));
      }
    cv::Mat rectified;
    cv::remap(alpha, rectified, map_x, map_y, cv::INTER_LINEAR, cv::BORDER_CONSTANT, 0);
    const cv::Mat u = residual_field(alpha, rectified);
    const double epe = syn::mean_epe(u, truth, alpha);
    std::printf("%s (%d x %d): mean EPE %.3f px (no residual %.3f px)\n", part, alpha.cols, alpha.rows, epe,
                syn::mean_epe(cv::Mat::zeros(u.size(), CV_32FC2), truth, alpha));
    EXPECT_LT(epe, 1.0) << part;
    total += epe;
  }
  EXPECT_LT(total / 6, 0.6);
}
