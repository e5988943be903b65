// N-way ARAP interpolation, field and texture blending (blend.hpp).
#include <gtest/gtest.h>

#include <cmath>
#include <iomanip>
#include <iostream>

#include "lattice_fixture.hpp"
#include "test_support.hpp"
#include "toonsynth/blend.hpp"

namespace toonsynth {
namespace {

constexpr double kPi = 3.14159265358979323846;

using testing::Lattice;
using testing::lattice;

double signed_area(const Points& v, const Triangles& t, int k) {
  const Eigen::Vector2d e1 = (v.row(t(k, 1)) - v.row(t(k, 0))).transpose();
  const Eigen::Vector2d e2 = (v.row(t(k, 2)) - v.row(t(k, 0))).transpose();
  return 0.5 * (e1.x() * e2.y() - e1.y() * e2.x());
}

Points rotate_about_centroid(const Points& v, double angle) {
  const Eigen::RowVector2d c = v.colwise().mean();
  Eigen::Matrix2d r;
  r << std::cos(angle), -std::sin(angle), std::sin(angle), std::cos(angle);
  Points out(v.rows(), 2);
  for (Eigen::Index i = 0; i < v.rows(); ++i) out.row(i) = c + (r * (v.row(i) - c).transpose()).transpose();
  return out;
}

// A smooth non-rigid deformation: bend + stretch + shift.
Points bend(const Points& v, double amount) {
  Points out(v.rows(), 2);
  for (Eigen::Index i = 0; i < v.rows(); ++i) {
    const double x = v(i, 0), y = v(i, 1);
    out.row(i) << 1.1 * x + amount * std::sin(y / 15.0) + 3, y + amount * 0.02 * (x - 30) * (x - 30) / 10 - 2;
  }
  return out;
}

double max_abs_diff(const Points& a, const Points& b) { return (a - b).cwiseAbs().maxCoeff(); }

TEST(BlendSolver, IdenticalExamplesReturnThatExample) {
  const Lattice m = lattice(12, 20, 8);
  const BlendSolver solver(m.v, m.t);
  const Points example = bend(m.v, 6);
  const Points out = solver.blend({example, example, example}, {0.2, 0.3, 0.5});
  EXPECT_LE(max_abs_diff(out, example), 1e-4);
}

TEST(BlendSolver, RotatedByMinusAndPlus60BlendsToRestWithoutShrinking) {
  const Lattice m = lattice(10, 16, 8);
  const BlendSolver solver(m.v, m.t);
  const Points a = rotate_about_centroid(m.v, -kPi / 3), b = rotate_about_centroid(m.v, kPi / 3);
  const Points arap = solver.blend({a, b}, {0.5, 0.5});
  const Points linear = 0.5 * (a + b);
  double arap_min = 1e9, arap_max = 0, linear_max = 0;
  for (int t = 0; t < solver.num_triangles(); ++t) {
    const double rest = signed_area(m.v, m.t, t);
    arap_min = std::min(arap_min, signed_area(arap, m.t, t) / rest);
    arap_max = std::max(arap_max, signed_area(arap, m.t, t) / rest);
    linear_max = std::max(linear_max, signed_area(linear, m.t, t) / rest);
  }
  std::cout << std::setprecision(6) << "[ area / rest area ] ARAP blend " << arap_min << " .. " << arap_max
            << ", linear vertex blend <= " << linear_max << "\n";
  EXPECT_GE(arap_min, 0.99);
  EXPECT_LE(arap_max, 1.01);
  EXPECT_NEAR(linear_max, 0.25, 1e-9);  // cos(60 deg)^2: the linear blend shrinks the part to a quarter
  EXPECT_LE(max_abs_diff(arap, m.v), 1e-4);  // and it is the unrotated shape, centred where the examples are
}

TEST(BlendSolver, AnglesStayConsistentAlongAStripBentPastPi) {
  // A long strip rolled into an arc of 300 degrees: its triangles' angles run 0..300 deg, which
  // wrapped to (-pi, pi] would jump. Halfway to the rest shape every angle must be half the example's.
  const Lattice m = lattice(60, 2, 5, {0, 0});
  const BlendSolver solver(m.v, m.t);
  const double length = 300.0, radius = length / (300.0 * kPi / 180.0);
  Points arc(m.v.rows(), 2);
  for (Eigen::Index i = 0; i < m.v.rows(); ++i) {
    const double phi = m.v(i, 0) / radius, r = radius - m.v(i, 1);
    arc.row(i) << r * std::sin(phi), radius - r * std::cos(phi);
  }
  const Points out = solver.blend({arc, m.v}, {0.5, 0.5});
  const auto example_split = solver.rotation_stretch(arc);
  const auto out_split = solver.rotation_stretch(out);
  for (int t = 0; t < solver.num_triangles(); ++t)
    EXPECT_NEAR(out_split[t].angle, 0.5 * example_split[t].angle, 0.02) << "triangle " << t;
  EXPECT_GT(example_split.back().angle, 4.5);  // the walk unrolled the angles past pi
}

TEST(BlendSolver, TranslationIsTheWeightedCentroid) {
  const Lattice m = lattice(6, 6, 10);
  const BlendSolver solver(m.v, m.t);
  Points a = m.v, b = m.v;
  a.col(0).array() += 10;
  b.col(0).array() -= 4;
  b.col(1).array() += 6;
  const Points out = solver.blend({a, b}, {0.25, 0.75});
  Points expected = m.v;
  expected.col(0).array() += 0.25 * 10 - 0.75 * 4;
  expected.col(1).array() += 0.75 * 6;
  EXPECT_LE(max_abs_diff(out, expected), 1e-6);
}

TEST(BlendSolver, BoneLocalFramesFactorOutTheLimbRotation) {
  // The same deformed limb seen at +170 and -170 degrees: blended in its bone frames it keeps its shape
  // (a blend of the raw meshes would have to turn through 0 or 180 and mix the two).
  const Lattice m = lattice(4, 12, 6);
  const BlendSolver solver(m.v, m.t);
  const Points shape = bend(m.v, 3);
  std::vector<Points> examples;
  std::vector<Similarity2> to_local;
  for (double deg : {170.0, -170.0}) {
    Similarity2 frame;
    frame.angle = deg * kPi / 180;
    frame.translation = Eigen::Vector2d(200, 100);
    examples.push_back(frame.apply(shape));
    to_local.push_back(frame.inverse());
  }
  const Points out = solver.blend(examples, {0.5, 0.5}, to_local);
  EXPECT_LE(max_abs_diff(out, shape), 1e-6);
}

TEST(BlendSolver, DisconnectedComponentsEachKeepTheirCentroid) {
  Lattice a = lattice(3, 3, 5, {0, 0}), b = lattice(3, 3, 5, {100, 0});
  Lattice m;
  m.v.resize(a.v.rows() + b.v.rows(), 2);
  m.v << a.v, b.v;
  m.t.resize(a.t.rows() + b.t.rows(), 3);
  m.t << a.t, (b.t.array() + int(a.v.rows())).matrix();
  const BlendSolver solver(m.v, m.t);
  EXPECT_EQ(solver.num_components(), 2);
  const Points r1 = rotate_about_centroid(m.v, 0.3);
  const Points out = solver.blend({r1, m.v}, {0.5, 0.5});
  for (int c = 0; c < 2; ++c) {
    Eigen::RowVector2d mean_out = Eigen::RowVector2d::Zero(), mean_lin = Eigen::RowVector2d::Zero();
    int n = 0;
    for (int v = 0; v < solver.num_vertices(); ++v)
      if (solver.vertex_component()[v] == c) {
        mean_out += out.row(v);
        mean_lin += 0.5 * (r1.row(v) + m.v.row(v));
        ++n;
      }
    EXPECT_LE((mean_out - mean_lin).norm() / n, 1e-9);
  }
}

TEST(BlendSolver, BadInputIsAClearError) {
  const Lattice m = lattice(4, 4, 10);
  const BlendSolver solver(m.v, m.t);
  auto message = [](auto&& call) { return testing::error_message(call); };
  EXPECT_NE(message([&] { solver.blend({m.v, m.v}, {0.5, 0.4}); }).find("sum to 1"), std::string::npos);
  EXPECT_NE(message([&] { solver.blend({}, {}); }).find("empty vote"), std::string::npos);
  const Lattice other = lattice(5, 4, 10);
  EXPECT_NE(message([&] { solver.blend({m.v, other.v}, {0.5, 0.5}); }).find("different topology"), std::string::npos);
  Triangles flipped = m.t;
  std::swap(flipped(0, 1), flipped(0, 2));
  EXPECT_NE(message([&] { solver.blend({m.v, m.v}, {0.5, 0.5}, {}, {m.t, flipped}); }).find("different topology"),
            std::string::npos);
  EXPECT_NE(message([&] { solver.blend({m.v}, {1.0, 0.0}); }).find("entries"), std::string::npos);
  EXPECT_NE(message([&] { solver.blend({m.v, m.v}, {1.5, -0.5}); }).find(">= 0"), std::string::npos);
  Triangles broken = m.t;
  broken(3, 2) = 999;
  EXPECT_NE(message([&] { BlendSolver(m.v, broken); }).find("triangle 3"), std::string::npos);
}

TEST(BlendTextures, BlendsInPremultipliedAlphaAndReturnsStraight) {
  cv::Mat red(1, 2, CV_32FC4, cv::Scalar(1, 0, 0, 1)), blue(1, 2, CV_32FC4, cv::Scalar(0, 0, 1, 0));
  blue.at<cv::Vec4f>(0, 1) = cv::Vec4f(0, 0, 1, 1);
  const cv::Mat out = blend_textures({red, blue}, {0.5, 0.5});
  // Pixel 0: a transparent blue contributes nothing to the colour, only to coverage.
  EXPECT_NEAR(out.at<cv::Vec4f>(0, 0)[0], 1.0f, 1e-6);
  EXPECT_NEAR(out.at<cv::Vec4f>(0, 0)[2], 0.0f, 1e-6);
  EXPECT_NEAR(out.at<cv::Vec4f>(0, 0)[3], 0.5f, 1e-6);
  EXPECT_NEAR(out.at<cv::Vec4f>(0, 1)[0], 0.5f, 1e-6);
  EXPECT_NEAR(out.at<cv::Vec4f>(0, 1)[2], 0.5f, 1e-6);
  EXPECT_NEAR(out.at<cv::Vec4f>(0, 1)[3], 1.0f, 1e-6);
  cv::Mat u8(4, 4, CV_8UC4, cv::Scalar(255, 128, 0, 255));
  const cv::Mat roi = blend_textures({u8}, {1.0}, cv::Rect(1, 1, 2, 3));
  EXPECT_EQ(roi.size(), cv::Size(2, 3));
  EXPECT_NEAR(roi.at<cv::Vec4f>(2, 1)[1], 128.0f / 255.0f, 1e-6);
  EXPECT_THROW(blend_textures({u8, red}, {0.5, 0.5}), std::invalid_argument);
}

TEST(BlendFields, WeightedSumWithNaNAsNoField) {
  cv::Mat a(2, 3, CV_32FC2, cv::Scalar(2, -4)), b(2, 3, CV_32FC2, cv::Scalar(6, 8));
  b.at<cv::Vec2f>(1, 2) = cv::Vec2f(std::nanf(""), 0);
  const cv::Mat out = blend_fields({a, b}, {0.75, 0.25});
  EXPECT_FLOAT_EQ(out.at<cv::Vec2f>(0, 0)[0], 3.0f);
  EXPECT_FLOAT_EQ(out.at<cv::Vec2f>(0, 0)[1], -1.0f);
  EXPECT_FLOAT_EQ(out.at<cv::Vec2f>(1, 2)[0], 1.5f);
  EXPECT_THROW(blend_fields({a, b}, {0.75, 0.75}), std::invalid_argument);
  EXPECT_THROW(blend_fields({}, {}), std::invalid_argument);
}

TEST(FitSimilarity, RecoversAKnownTransform) {
  Similarity2 s;
  s.scale = 1.3;
  s.angle = 2.5;
  s.translation = Eigen::Vector2d(4, -7);
  Points from(3, 2);
  from << 0, 0, 10, 2, 3, 8;
  const Similarity2 fit = fit_similarity(from, s.apply(from), true);
  EXPECT_NEAR(fit.scale, 1.3, 1e-12);
  EXPECT_NEAR(fit.angle, 2.5, 1e-12);
  EXPECT_LE((fit.translation - s.translation).norm(), 1e-9);
  const Similarity2 rigid = fit_similarity(from, s.apply(from), false);
  EXPECT_EQ(rigid.scale, 1.0);
  EXPECT_NEAR(rigid.angle, 2.5, 1e-12);
  EXPECT_LE(max_abs_diff(s.inverse().apply(s.apply(from)), from), 1e-12);
}

}  // namespace
}  // namespace toonsynth
