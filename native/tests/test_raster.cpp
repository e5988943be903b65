// Rasterising layers and composing exemplar layers (raster.hpp).
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <iostream>
#include <opencv2/imgproc.hpp>

#include "render_fixture.hpp"
#include "toonsynth/raster.hpp"

namespace toonsynth {
namespace {

using namespace testing;

TEST(RenderLayers, KnownDeformationReproducesTheWarpedImage) {
  const WarpedDisk disk;
  LayerDraw draw;
  draw.rest = &disk.mesh.v;
  draw.triangles = &disk.mesh.t;
  draw.posed = disk.posed();
  draw.texture = disk.texture;
  draw.residual = disk.residual;
  draw.layer_index = 2;
  disk.expect_reproduced(render_layers({draw}, disk.size), 2, "known warp");
}

TEST(ComposedMap, IsTheMeshAffineMapAfterTheField) {
  // P affine (so exact on any triangle), u a known field: M(x) = A (x + u(x)) + t at pixel centres.
  const WarpedDisk disk;
  const cv::Rect grid(20, 30, 60, 40);
  const cv::Mat m = composed_map(disk.mesh.v, disk.mesh.t, disk.posed(), grid, disk.residual, {0, 0});
  ASSERT_EQ(m.size(), grid.size());
  double worst = 0;
  for (int i = 0; i < m.rows; ++i)
    for (int j = 0; j < m.cols; ++j) {
      const Eigen::Vector2d x(grid.x + j + 0.5, grid.y + i + 0.5);
      const cv::Vec2f u = disk.residual.at<cv::Vec2f>(grid.y + i, grid.x + j);
      const Eigen::Vector2d want = disk.a * (x + Eigen::Vector2d(u[0], u[1])) + disk.t;
      const cv::Vec2f got = m.at<cv::Vec2f>(i, j);
      worst = std::max(worst, (want - Eigen::Vector2d(got[0], got[1])).norm());
    }
  EXPECT_LE(worst, 1e-3);  // float32 storage of positions ~200 px
  // Just off the mesh (the lattice spans 4..124) the nearest triangle's map is extended (here the same
  // affine map); more than 32 px off, NaN.
  const cv::Mat near = composed_map(disk.mesh.v, disk.mesh.t, disk.posed(), cv::Rect(0, 0, 2, 2));
  const Eigen::Vector2d want = disk.a * Eigen::Vector2d(0.5, 0.5) + disk.t;
  EXPECT_NEAR(near.at<cv::Vec2f>(0, 0)[0], want.x(), 1e-3);
  EXPECT_NEAR(near.at<cv::Vec2f>(0, 0)[1], want.y(), 1e-3);
  const cv::Mat off = composed_map(disk.mesh.v, disk.mesh.t, disk.posed(), cv::Rect(160, 160, 2, 2));
  EXPECT_TRUE(std::isnan(off.at<cv::Vec2f>(0, 0)[0]));
  EXPECT_THROW(composed_map(disk.mesh.v, disk.mesh.t, disk.posed().topRows(3), grid), std::invalid_argument);
}

TEST(RenderLayers, AFoldShowsTheOpaqueSideWhateverTheTriangleOrder) {
  // A strip folded in half: its left (opaque) half is mirrored onto its right (transparent) half. Both
  // cover the same pixels; the opaque sample wins for either triangle order.
  const Lattice strip = lattice(0, 0, 40, 20, 4);
  cv::Mat tex = flat_rgba(cv::Size(48, 24), cv::Rect(0, 0, 20, 20), {1, 0, 0, 1});
  Points folded = strip.v;
  for (Eigen::Index v = 0; v < folded.rows(); ++v) folded(v, 0) = 20 + std::abs(folded(v, 0) - 20) + 10;
  const Triangles reversed = strip.t.colwise().reverse();
  for (const Triangles* tris : {&strip.t, &reversed}) {
    LayerDraw d;
    d.rest = &strip.v;
    d.triangles = tris;
    d.posed = folded;
    d.texture = tex;
    const RenderResult out = render_layers({d}, cv::Size(80, 30));
    int red = 0, holes = 0;
    for (int r = 2; r < 18; ++r)
      for (int c = 32; c < 48; ++c) {
        const cv::Vec4f p = out.rgba.at<cv::Vec4f>(r, c);
        red += p[3] == 1.0f && p[0] == 1.0f;
        holes += p[3] < 1.0f;
      }
    EXPECT_EQ(holes, 0);
    EXPECT_EQ(red, 16 * 16);
  }
}

TEST(RenderLayers, LaterLayersAreDrawnOnTop) {
  const Arm arm;
  std::vector<LayerDraw> draws;
  for (int l : {1, 0}) {
    LayerDraw d;
    d.rest = &arm.layers[l].rest;
    d.triangles = &arm.layers[l].triangles;
    d.posed = arm.layers[l].rest;
    d.texture = arm.layers[l].texture;
    d.layer_index = l;
    draws.push_back(d);
  }
  const RenderResult out = render_layers(draws, cv::Size(160, 100));
  EXPECT_EQ(out.labels.at<int>(50, 80), label_id(0, 0));  // the overlap shows the upper arm, drawn last
  EXPECT_EQ(out.labels.at<int>(50, 120), label_id(1, 0));
  EXPECT_EQ(out.labels.at<int>(10, 10), 0);
  EXPECT_FLOAT_EQ(out.rgba.at<cv::Vec4f>(50, 80)[0], 1.0f);
  EXPECT_FLOAT_EQ(out.rgba.at<cv::Vec4f>(50, 80)[2], 0.0f);
}

// Two flat-coloured layers with soft edges (alpha ramps across x for the back one, across y for the
// front one) at their rest pose: every output pixel is the analytic straight-alpha "over" of the two,
// the partly transparent rim and overlap included (an opaque-only comparison cannot see premultiplied
// colour left in the output, nor a wrong depth order where the front layer is partly transparent).
TEST(RenderLayers, SoftEdgesGiveTheAnalyticStraightAlphaOver) {
  const cv::Size size(60, 40);
  const Lattice grid = lattice(0, 0, 60, 40, 5);
  const cv::Vec3f back_colour(0.9f, 0.5f, 0.2f), front_colour(0.1f, 0.3f, 0.8f);
  auto back_alpha = [](int c) { return std::clamp((c - 5) / 30.0f, 0.0f, 1.0f); };
  auto front_alpha = [](int r) { return r < 20 ? 0.0f : std::min(0.15f * (r - 19), 0.9f); };  // never opaque
  cv::Mat back(size, CV_32FC4), front(size, CV_32FC4);
  for (int r = 0; r < size.height; ++r)
    for (int c = 0; c < size.width; ++c) {
      back.at<cv::Vec4f>(r, c) = cv::Vec4f(back_colour[0], back_colour[1], back_colour[2], back_alpha(c));
      front.at<cv::Vec4f>(r, c) = cv::Vec4f(front_colour[0], front_colour[1], front_colour[2], front_alpha(r));
    }
  std::vector<LayerDraw> draws(2);
  for (int l = 0; l < 2; ++l) {
    draws[l].rest = &grid.v;
    draws[l].triangles = &grid.t;
    draws[l].posed = grid.v;
    draws[l].texture = l ? front : back;
    draws[l].layer_index = l;
  }
  const RenderResult out = render_layers(draws, size);  // draws[1] (front) last: on top
  int partial = 0;
  double worst_colour = 0, worst_alpha = 0;
  for (int r = 0; r < size.height; ++r)
    for (int c = 0; c < size.width; ++c) {
      const float ab = back_alpha(c), af = front_alpha(r), a = af + ab * (1 - af);
      const cv::Vec4f o = out.rgba.at<cv::Vec4f>(r, c);
      worst_alpha = std::max(worst_alpha, double(std::abs(o[3] - a)));
      if (a <= 0) continue;
      partial += a < 1;
      for (int ch = 0; ch < 3; ++ch) {
        const float want = (front_colour[ch] * af + back_colour[ch] * ab * (1 - af)) / a;
        worst_colour = std::max(worst_colour, double(std::abs(o[ch] - want)));
      }
    }
  EXPECT_GT(partial, 1000);
  EXPECT_LT(worst_alpha, 1e-5);
  EXPECT_LT(worst_colour, 1e-4);
}

TEST(CompositeLayers, TopLayerWithAlphaAtLeastHalfLabelsThePixel) {
  cv::Mat back(4, 4, CV_8UC4, cv::Scalar(255, 0, 0, 255)), front(4, 4, CV_8UC4, cv::Scalar(0, 0, 255, 0));
  front(cv::Rect(0, 0, 2, 4)).setTo(cv::Scalar(0, 0, 255, 128));
  cv::Mat sub(4, 4, CV_8UC1, cv::Scalar(3));
  const RenderResult out = composite_layers({back, front}, {cv::Mat(), sub});
  EXPECT_EQ(out.labels.at<int>(0, 0), label_id(1, 3));
  EXPECT_EQ(out.labels.at<int>(0, 3), label_id(0, 0));
  EXPECT_NEAR(out.rgba.at<cv::Vec4f>(0, 0)[0], 127.0 / 255.0, 1e-3);  // half red under half blue
  EXPECT_NEAR(out.rgba.at<cv::Vec4f>(0, 0)[3], 1.0, 1e-6);
}

TEST(CompositeLayers, PartlyTransparentLayersGiveTheAnalyticStraightAlphaOver) {
  // Nothing opaque anywhere: the straight colour of the composite is (sum of premultiplied) / alpha.
  cv::Mat back(1, 3, CV_8UC4, cv::Scalar(200, 100, 40, 102)), front(1, 3, CV_8UC4, cv::Scalar(20, 60, 220, 0));
  front.at<cv::Vec4b>(0, 1) = cv::Vec4b(20, 60, 220, 51);
  front.at<cv::Vec4b>(0, 2) = cv::Vec4b(20, 60, 220, 153);
  const RenderResult out = composite_layers({back, front}, {});
  const double ab = 102 / 255.0;
  for (int c = 0; c < 3; ++c) {
    const double af = front.at<cv::Vec4b>(0, c)[3] / 255.0, a = af + ab * (1 - af);
    const cv::Vec4f o = out.rgba.at<cv::Vec4f>(0, c);
    EXPECT_NEAR(o[3], a, 1e-6) << c;
    for (int ch = 0; ch < 3; ++ch)
      EXPECT_NEAR(o[ch], (front.at<cv::Vec4b>(0, c)[ch] * af + back.at<cv::Vec4b>(0, c)[ch] * ab * (1 - af)) / (255.0 * a),
                  1e-5) << c << " " << ch;
  }
}

}  // namespace
}  // namespace toonsynth
