#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <limits>
#include <opencv2/imgproc.hpp>

#include "toonsynth/puppet.hpp"
#include "toonsynth/registration.hpp"

using namespace toonsynth;

namespace {
cv::Mat blank(int h, int w) { return cv::Mat(h, w, CV_8UC4, cv::Scalar::all(0)); }

// The lattice of an ellipse layer centred on an h x w canvas (turned 20 degrees), and an affine
// deformation of it, x -> a x + t.
struct AffineCase {
  LatticeMesh mesh;
  Eigen::Matrix2d a;
  Eigen::Vector2d t{5, -3};
  Points deformed;
  Eigen::Vector2d at(double x, double y) const { return a * Eigen::Vector2d(x, y) + t; }
};
AffineCase affine_ellipse(int h, int w, cv::Size axes) {
  cv::Mat img = blank(h, w);
  cv::ellipse(img, cv::Point(w / 2, h / 2), axes, 20, 0, 360, cv::Scalar(90, 180, 30, 255), -1);
  AffineCase c;
  c.mesh = build_lattice_mesh(img);
  c.a << 1.1, 0.2, -0.1, 0.9;
  c.deformed = (c.mesh.rest * c.a.transpose()).rowwise() + c.t.transpose();
  return c;
}
}  // namespace

TEST(Puppet, SolidSquareIsAnOrdinaryLattice) {
  cv::Mat img = blank(64, 64);
  img(cv::Rect(16, 16, 32, 32)).setTo(cv::Scalar(200, 100, 50, 255));
  LatticeMesh m = build_lattice_mesh(img, 8, 0);
  EXPECT_EQ(m.cell_size, 8);
  EXPECT_EQ(m.cells.rows(), 16);
  EXPECT_EQ(m.rest.rows(), 25);
  EXPECT_EQ(m.triangles.rows(), 32);
  EXPECT_EQ(cv::countNonZero(m.cell_of_pixel >= 0), 32 * 32);
  // Cell size rule: clamp(min(bbox) / 8, 6, 16); 32 / 8 = 4 -> 6.
  EXPECT_EQ(build_lattice_mesh(img).cell_size, 6);
}

TEST(Puppet, LatticeExpansionDoesNotWeldStrands) {
  cv::Mat img = blank(64, 64);
  img(cv::Rect(10, 8, 4, 48)).setTo(cv::Scalar::all(255));
  img(cv::Rect(20, 8, 4, 48)).setTo(cv::Scalar::all(255));  // same grid squares, 6 px apart
  LatticeMesh m = build_lattice_mesh(img, 16, 1);
  const int a = m.cell_of_pixel.at<int>(30, 11), b = m.cell_of_pixel.at<int>(30, 21);
  ASSERT_GE(a, 0);
  ASSERT_GE(b, 0);
  EXPECT_NE(a, b);
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) EXPECT_NE(m.cells(a, i), m.cells(b, j));
  // The strand's own cells stay connected along it.
  const int below = m.cell_of_pixel.at<int>(50, 11);
  EXPECT_EQ(m.cells(a, 3), m.cells(below, 0));
}

TEST(Puppet, DenseMapIsExactForAffineDeformations) {
  const AffineCase c = affine_ellipse(80, 90, cv::Size(30, 20));
  const LatticeMesh& m = c.mesh;
  const Points& d = c.deformed;
  const cv::Mat map = dense_map(m, d);
  int covered = 0;
  for (int y = 0; y < map.rows; ++y)
    for (int x = 0; x < map.cols; ++x) {
      const cv::Vec2f q = map.at<cv::Vec2f>(y, x);
      if (m.cell_of_pixel.at<int>(y, x) < 0) {
        EXPECT_TRUE(std::isnan(q[0]));
        continue;
      }
      ++covered;
      const Eigen::Vector2d want = c.at(x + 0.5, y + 0.5);
      EXPECT_NEAR(q[0], want.x(), 1e-3);
      EXPECT_NEAR(q[1], want.y(), 1e-3);
    }
  EXPECT_GT(covered, 1500);
  // Off-mesh points extrapolate from the nearest cell, still exactly for an affine map.
  const Eigen::Vector2d p(2, 2);
  EXPECT_NEAR((deform_point(m, d, locate(m, p)) - c.at(p.x(), p.y())).norm(), 0, 1e-9);
}

TEST(Puppet, DenseMapOfACropIsThatCropOfTheFullMap) {
  cv::Mat img = blank(80, 90);
  cv::ellipse(img, cv::Point(45, 40), cv::Size(30, 20), 20, 0, 360, cv::Scalar(90, 180, 30, 255), -1);
  LatticeMesh m = build_lattice_mesh(img);
  Points d = m.rest;
  for (Eigen::Index v = 0; v < d.rows(); ++v) d.row(v) += Eigen::RowVector2d(std::sin(0.3 * v), std::cos(0.7 * v));
  const cv::Mat full = dense_map(m, d);
  for (const cv::Rect crop : {cv::Rect(0, 0, 90, 80), cv::Rect(7, 11, 50, 33), cv::Rect(89, 79, 1, 1)}) {
    const cv::Mat part = dense_map(m, d, crop);
    ASSERT_EQ(part.size(), crop.size());
    // Bit for bit, NaN where the full map is NaN (memcmp: NaN != NaN).
    for (int y = 0; y < crop.height; ++y)
      EXPECT_EQ(std::memcmp(part.ptr(y), full(crop).ptr(y), crop.width * sizeof(cv::Vec2f)), 0) << "row " << y;
  }
  for (const cv::Rect crop : {cv::Rect(-1, 0, 10, 10), cv::Rect(85, 0, 10, 10), cv::Rect(0, 0, 0, 5)})
    EXPECT_THROW(dense_map(m, d, crop), std::invalid_argument);
}

TEST(Puppet, DenseMapExtendedPastTheMeshContinuesItsNearestCell) {
  // Affine: the extension is that affine map exactly, as far as it reaches and no further.
  const AffineCase c = affine_ellipse(90, 100, cv::Size(30, 14));
  const LatticeMesh& m = c.mesh;
  const Points& affine = c.deformed;
  const double reach = 6;
  const cv::Mat plain = dense_map(m, affine, cv::Rect(0, 0, 100, 90));
  const cv::Mat ext = dense_map(m, affine, cv::Rect(0, 0, 100, 90), reach);
  cv::Mat dist;
  cv::distanceTransform(m.cell_of_pixel < 0, dist, cv::DIST_L2, cv::DIST_MASK_PRECISE);
  int extended = 0;
  for (int y = 0; y < 90; ++y)
    for (int x = 0; x < 100; ++x) {
      const cv::Vec2f q = ext.at<cv::Vec2f>(y, x);
      const float d = dist.at<float>(y, x);
      if (d == 0) {  // on the mesh: the plain map, bit for bit
        EXPECT_EQ(std::memcmp(&q, &plain.at<cv::Vec2f>(y, x), sizeof q), 0);
        continue;
      }
      if (d > reach + 0.5) {
        EXPECT_TRUE(std::isnan(q[0])) << x << ", " << y;
        continue;
      }
      if (d < reach - 0.5) {
        ASSERT_FALSE(std::isnan(q[0])) << x << ", " << y;
        ++extended;
      }
      if (std::isnan(q[0])) continue;
      const Eigen::Vector2d want = c.at(x + 0.5, y + 0.5);
      EXPECT_NEAR(q[0], want.x(), 1e-3);
      EXPECT_NEAR(q[1], want.y(), 1e-3);
    }
  EXPECT_GT(extended, 600);
  // Bent: each extended pixel continues the map next to it (the nearest covered pixel's cell, not a
  // far one): it stays within the bend's stretch (about 1.4 at most) times the distance of a covered pixel.
  Points bent = m.rest;
  for (Eigen::Index v = 0; v < bent.rows(); ++v) {
    const double u = (m.rest(v, 0) - 50) / 30;
    bent(v, 1) += 8 * u * u;
  }
  const cv::Mat bmap = dense_map(m, bent, cv::Rect(0, 0, 100, 90), reach);
  double worst = 0;
  for (int y = 0; y < 90; ++y)
    for (int x = 0; x < 100; ++x) {
      const cv::Vec2f q = bmap.at<cv::Vec2f>(y, x);
      if (dist.at<float>(y, x) == 0 || std::isnan(q[0])) continue;
      double best = 1e9;  // the nearest covered pixel, searched directly
      cv::Vec2f p;
      for (int i = std::max(0, y - 8); i < std::min(90, y + 9); ++i)
        for (int j = std::max(0, x - 8); j < std::min(100, x + 9); ++j)
          if (m.cell_of_pixel.at<int>(i, j) >= 0 && std::hypot(i - y, j - x) < best)
            best = std::hypot(i - y, j - x), p = bmap.at<cv::Vec2f>(i, j);
      ASSERT_LT(best, 1e9);
      worst = std::max(worst, std::hypot(q[0] - p[0], q[1] - p[1]) / best);
    }
  EXPECT_LE(worst, 1.5);
  EXPECT_THROW(dense_map(m, bent, cv::Rect(0, 0, 100, 90), -1), std::invalid_argument);
}

TEST(Puppet, RenderOfRestMeshReproducesTheLayer) {
  cv::Mat img = blank(60, 60);
  cv::circle(img, cv::Point(30, 30), 18, cv::Scalar(255, 0, 0, 255), -1);
  LatticeMesh m = build_lattice_mesh(img);
  cv::Mat out = render_layer(m, img, m.rest, 60, 60);
  int mismatch = 0;
  for (int y = 0; y < 60; ++y)
    for (int x = 0; x < 60; ++x) mismatch += (out.at<cv::Vec4f>(y, x)[3] > 0.5f) != (img.at<cv::Vec4b>(y, x)[3] > 127);
  EXPECT_EQ(mismatch, 0);
}

TEST(Puppet, ValidationNamesTheProblem) {
  Puppet p;
  p.height = 32;
  p.width = 32;
  Layer l;
  l.name = "arm";
  l.rgba = blank(32, 32);
  p.layers.push_back(l);
  EXPECT_THROW(
      {
        try {
          validate_puppet(p);
        } catch (const std::invalid_argument& e) {
          EXPECT_STREQ(e.what(), "layer 'arm': is empty (alpha is zero everywhere)");
          throw;
        }
      },
      std::invalid_argument);
  p.layers[0].rgba(cv::Rect(4, 4, 10, 10)).setTo(cv::Scalar::all(255));
  p.layers[0].attachments.push_back({18, Eigen::Vector2d(5, 5)});
  EXPECT_THROW(validate_puppet(p), std::invalid_argument);
  p.layers[0].attachments[0].joint = 17;
  EXPECT_NO_THROW(validate_puppet(p));
  p.layers[0].rgba = blank(32, 31);
  EXPECT_THROW(validate_puppet(p), std::invalid_argument);
}

TEST(Puppet, PointsThatAreNotFiniteOrFarOffTheCanvasAreRefused) {
  // NaN and 1e30 attachment or junction points used to reach the pixel lookups (a segfault).
  Puppet p;
  p.height = p.width = 32;
  for (const char* name : {"a", "b"}) {
    Layer l;
    l.name = name;
    l.rgba = blank(32, 32);
    l.rgba(cv::Rect(4, 4, 20, 20)).setTo(cv::Scalar::all(255));
    l.attachments.push_back({0, Eigen::Vector2d(10, 10)});
    p.layers.push_back(l);
  }
  p.junctions.push_back({0, 1, Eigen::Vector2d(12, 12), Eigen::Vector2d(12, 12)});
  EXPECT_NO_THROW(validate_puppet(p));
  const double nan = std::numeric_limits<double>::quiet_NaN(), inf = std::numeric_limits<double>::infinity();
  for (const Eigen::Vector2d bad : {Eigen::Vector2d(nan, 5), Eigen::Vector2d(1e30, 5), Eigen::Vector2d(5, -inf),
                                    Eigen::Vector2d(5, 2 * 32 + 1)}) {
    Puppet q = p;
    q.layers[1].attachments[0].point = bad;
    EXPECT_THROW(validate_puppet(q), std::invalid_argument);
    EXPECT_THROW(prepare_puppet(q, 0, 1), std::invalid_argument);
    q = p;
    q.junctions[0].point_b = bad;
    EXPECT_THROW(prepare_puppet(q, 0, 1), std::invalid_argument);
  }
  // A joint a little off the canvas is a real pose, not an error.
  p.layers[0].attachments[0].point = Eigen::Vector2d(-20, 40);
  EXPECT_NO_THROW(prepare_puppet(p, 0, 1));
  const LatticeMesh mesh = build_lattice_mesh(p.layers[0].rgba, 0, 2, "a");
  EXPECT_THROW(locate(mesh, Eigen::Vector2d(nan, 1)), std::invalid_argument);
  EXPECT_THROW(locate(mesh, Eigen::Vector2d(1e30, 1)), std::invalid_argument);
  EXPECT_GE(locate(mesh, Eigen::Vector2d(-20, 40)).cell, 0);  // off the mesh: the nearest cell
}

TEST(Puppet, TemplateJointsAreTheMeansOfTheAttachmentPoints) {
  Puppet p;
  p.height = 40;
  p.width = 60;
  p.joint_count = 4;
  for (int l = 0; l < 2; ++l) {
    Layer layer;
    layer.name = l ? "fore" : "upper";
    layer.rgba = blank(40, 60);
    layer.rgba(cv::Rect(5 + 25 * l, 15, 25, 10)).setTo(cv::Scalar::all(255));
    p.layers.push_back(layer);
  }
  p.layers[0].attachments = {{0, {5, 20}}, {1, {30, 20}}};
  p.layers[1].attachments = {{1, {33, 23}}, {2, {55, 20}}};
  const Points j = template_joints(p);
  ASSERT_EQ(j.rows(), 4);
  EXPECT_EQ(j.row(0), Eigen::RowVector2d(5, 20));
  EXPECT_EQ(j.row(1), Eigen::RowVector2d(31.5, 21.5));  // the mean of (30, 20) and (33, 23)
  EXPECT_EQ(j.row(2), Eigen::RowVector2d(55, 20));
  EXPECT_TRUE(std::isnan(j(3, 0)) && std::isnan(j(3, 1)));  // no layer on joint 3
}
