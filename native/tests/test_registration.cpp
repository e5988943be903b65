#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <iostream>
#include <opencv2/imgproc.hpp>

#include "toonsynth/registration.hpp"

using namespace toonsynth;

namespace {

// A textured ellipse layer (a 2D pattern, so the interior pins motion in both directions; stripes
// along a long part would leave it free to slide along its axis, the aperture problem).
cv::Mat ellipse_layer(int size, cv::Point centre, cv::Size axes, double angle, cv::Scalar colour, bool textured = true) {
  cv::Mat img(size, size, CV_8UC4, cv::Scalar::all(0));
  cv::ellipse(img, centre, axes, angle, 0, 360, colour, -1, cv::LINE_AA);
  if (!textured) return img;
  for (int y = 0; y < size; ++y)
    for (int x = 0; x < size; ++x) {
      cv::Vec4b& p = img.at<cv::Vec4b>(y, x);
      if (p[3] == 0) continue;
      const double s = 0.7 + 0.3 * std::sin(0.4 * x) * std::sin(0.3 * y);
      for (int c = 0; c < 3; ++c) p[c] = cv::saturate_cast<uchar>(p[c] * s);
    }
  return img;
}

struct Case {
  PreparedPuppet pp;
  std::vector<cv::Mat> frame;
  std::vector<cv::Matx23d> motion;  // true template -> frame affine per layer
  Points source;
};

Case make_case(bool textured = true) {
  Puppet p;
  p.height = p.width = 256;
  const cv::Point centres[2] = {{90, 120}, {170, 130}};
  const double tilt[2] = {30, -60};
  for (int l = 0; l < 2; ++l) {
    Layer layer;
    layer.name = l ? "b" : "a";
    layer.rgba = ellipse_layer(256, centres[l], cv::Size(50, 22), tilt[l], cv::Scalar(200, 120 + 60 * l, 60, 255), textured);
    const double t = tilt[l] * CV_PI / 180;
    for (int e = -1; e <= 1; e += 2)
      layer.attachments.push_back({2 * l + (e > 0),
                                   Eigen::Vector2d(centres[l].x + 0.5 + e * 40 * std::cos(t), centres[l].y + 0.5 + e * 40 * std::sin(t))});
    p.layers.push_back(layer);
  }
  Case c{prepare_puppet(p), {}, {}, Points::Constant(18, 2, std::numeric_limits<double>::quiet_NaN())};
  const double rot[2] = {12, -20}, dx[2] = {6, -5}, dy[2] = {-4, 7};
  for (int l = 0; l < 2; ++l) {
    cv::Mat m = cv::getRotationMatrix2D(cv::Point2f(centres[l]), rot[l], 1.0);
    m.at<double>(0, 2) += dx[l];
    m.at<double>(1, 2) += dy[l];
    cv::Mat frame;
    cv::warpAffine(p.layers[l].rgba, frame, m, p.layers[l].rgba.size(), cv::INTER_LINEAR, cv::BORDER_CONSTANT);
    c.frame.push_back(frame);
    // warpAffine works on pixel indices; our coordinates put pixel centres at +0.5.
    cv::Matx23d a(m);
    const double tx = a(0, 2) + 0.5 - a(0, 0) * 0.5 - a(0, 1) * 0.5, ty = a(1, 2) + 0.5 - a(1, 0) * 0.5 - a(1, 1) * 0.5;
    a(0, 2) = tx;
    a(1, 2) = ty;
    c.motion.push_back(a);
    for (const Attachment& at : p.layers[l].attachments) {
      const Eigen::Vector2d q(a(0, 0) * at.point.x() + a(0, 1) * at.point.y() + a(0, 2),
                              a(1, 0) * at.point.x() + a(1, 1) * at.point.y() + a(1, 2));
      c.source.row(at.joint) = (q + Eigen::Vector2d(4, -3)).transpose();  // an imperfect skeleton
    }
  }
  return c;
}

// Mean endpoint error of the dense map over the layer's opaque pixels.
double layer_epe(const Case& c, const FrameRegistration& r, int l) {
  const cv::Mat map = dense_map(c.pp.meshes[l], r.deformed[l]);
  const cv::Matx23d& a = c.motion[l];
  double sum = 0;
  int n = 0;
  for (int y = 0; y < map.rows; ++y)
    for (int x = 0; x < map.cols; ++x) {
      if (c.pp.puppet.layers[l].rgba.at<cv::Vec4b>(y, x)[3] < 128) continue;
      const cv::Vec2f q = map.at<cv::Vec2f>(y, x);
      const double px = x + 0.5, py = y + 0.5;
      sum += std::hypot(q[0] - (a(0, 0) * px + a(0, 1) * py + a(0, 2)), q[1] - (a(1, 0) * px + a(1, 1) * py + a(1, 2)));
      ++n;
    }
  return sum / n;
}

}  // namespace

TEST(Registration, RecoversPerLayerRigidMotions) {
  const Case c = make_case();
  const std::vector<Points> start = initial_deformation(c.pp, c.source);
  FrameRegistration init{start, {}, 0, 0};
  const FrameRegistration r = register_frame(c.pp, c.frame, {}, c.source, {});
  for (int l = 0; l < 2; ++l) {
    EXPECT_GT(layer_epe(c, init, l), 3.0) << "layer " << l;
    EXPECT_LT(layer_epe(c, r, l), 0.5) << "layer " << l;
  }
  // S_p: the deformed attachments, here the true moved joints.
  for (int l = 0; l < 2; ++l)
    for (const Attachment& at : c.pp.puppet.layers[l].attachments) {
      const cv::Matx23d& a = c.motion[l];
      const Eigen::Vector2d want(a(0, 0) * at.point.x() + a(0, 1) * at.point.y() + a(0, 2),
                                 a(1, 0) * at.point.x() + a(1, 1) * at.point.y() + a(1, 2));
      EXPECT_LT((r.stylized_joints.row(at.joint).transpose() - want).norm(), 1.0);
    }
  EXPECT_TRUE(std::isnan(r.stylized_joints(10, 0)));
}

TEST(Registration, PinsAreHonouredAndResultsAreDeterministic) {
  const Case c = make_case();
  const Eigen::Vector2d held = c.pp.meshes[1].rest.row(3).transpose() + Eigen::Vector2d(10, 10);
  const std::vector<Pin> pins = {{1, 3, held}};
  const FrameRegistration a = register_frame(c.pp, c.frame, {}, c.source, pins);
  const FrameRegistration b = register_frame(c.pp, c.frame, {}, c.source, pins);
  EXPECT_EQ(a.deformed[1].row(3), held.transpose());
  for (int l = 0; l < 2; ++l) EXPECT_TRUE(a.deformed[l] == b.deformed[l]);
}

TEST(Registration, TemplateRegistersToItself) {
  const Case c = make_case();
  Points so = c.source;
  // With the frame = the template and a skeleton at the template attachments the mesh stays at rest.
  for (int l = 0; l < 2; ++l)
    for (const Attachment& at : c.pp.puppet.layers[l].attachments) so.row(at.joint) = at.point.transpose();
  const std::vector<cv::Mat> frame = {c.pp.puppet.layers[0].rgba, c.pp.puppet.layers[1].rgba};
  const FrameRegistration r = register_frame(c.pp, frame, {}, so, {});
  for (int l = 0; l < 2; ++l) EXPECT_LT((r.deformed[l] - c.pp.meshes[l].rest).cwiseAbs().maxCoeff(), 1e-9);
}

namespace {
int flipped_triangles(const LatticeMesh& m, const Points& d) {
  int n = 0;
  for (int t = 0; t < m.triangles.rows(); ++t) {
    const Eigen::Vector2d a = d.row(m.triangles(t, 0)).transpose(), b = d.row(m.triangles(t, 1)).transpose(),
                          c = d.row(m.triangles(t, 2)).transpose();
    n += (b - a).x() * (c - a).y() - (b - a).y() * (c - a).x() <= 0;
  }
  return n;
}
}  // namespace

TEST(Registration, FlippedCellsAreUntangledAndFlipFreeLatticesKept) {
  const Case c = make_case();
  // A start with a fold: one interior vertex thrown across two cells. One push, no regularisation,
  // so only the final untangling can unfold it.
  std::vector<Points> start = initial_deformation(c.pp, c.source);
  const LatticeMesh& m = c.pp.meshes[0];
  const int v = m.cells(m.cells.rows() / 2, 0);
  start[0].row(v) += Eigen::RowVector2d(2.5 * m.cell_size, 2.5 * m.cell_size);
  RegistrationParams params;
  params.levels = 1;
  params.max_iterations = 1;
  params.regularize_passes = 0;
  params.untangle_passes = 0;
  const FrameRegistration folded = register_frame(c.pp, c.frame, {}, c.source, {}, params, start);
  ASSERT_GT(flipped_triangles(m, folded.deformed[0]), 0);
  params.untangle_passes = 32;
  const FrameRegistration fixed = register_frame(c.pp, c.frame, {}, c.source, {}, params, start);
  EXPECT_EQ(flipped_triangles(m, fixed.deformed[0]), 0);
  // Layer 1 had no fold: untangling leaves it bit for bit.
  EXPECT_TRUE(fixed.deformed[1] == folded.deformed[1]);
  // A whole registration without flips is the same with or without untangling.
  RegistrationParams plain, off;
  off.untangle_passes = 0;
  const FrameRegistration a = register_frame(c.pp, c.frame, {}, c.source, {}, plain);
  const FrameRegistration b = register_frame(c.pp, c.frame, {}, c.source, {}, off);
  for (int l = 0; l < 2; ++l) {
    EXPECT_EQ(flipped_triangles(c.pp.meshes[l], b.deformed[l]), 0);
    EXPECT_TRUE(a.deformed[l] == b.deformed[l]);
  }
}

TEST(Registration, BadInputIsNamed) {
  const Case c = make_case();
  EXPECT_THROW(register_frame(c.pp, {c.frame[0]}, {}, c.source, {}), std::invalid_argument);
  EXPECT_THROW(register_frame(c.pp, c.frame, {}, Points::Zero(5, 2), {}), std::invalid_argument);
  EXPECT_THROW(register_frame(c.pp, c.frame, {}, c.source, {{1, 100000, Eigen::Vector2d(0, 0)}}), std::invalid_argument);
  std::vector<cv::Mat> wrong = {c.frame[0], cv::Mat(10, 10, CV_8UC4, cv::Scalar::all(0))};
  EXPECT_THROW(register_frame(c.pp, wrong, {}, c.source, {}), std::invalid_argument);
  RegistrationParams negative;
  negative.untangle_passes = -1;
  EXPECT_THROW(register_frame(c.pp, c.frame, {}, c.source, {}, negative), std::invalid_argument);
}

TEST(Registration, AffineStartFindsAStretchedLayerFarFromItsSkeleton) {
  // Flat-painted layers (no texture inside: only the outline shows motion) stretched 20 % along their
  // axes, turned 50 degrees and moved 25 px, while the skeleton still says "template pose". The affine
  // start (ECC on the layers' own alpha, from the skeleton's start and from the shapes' centroids and
  // axes) finds them and the shape matching keeps the stretch; from the rigid start the outline's
  // pushes alone leave the ellipses short and off.
  Case c = make_case(false);
  for (int l = 0; l < 2; ++l) {
    const Layer& layer = c.pp.puppet.layers[l];
    const Eigen::Vector2d p = layer.attachments[0].point, q = layer.attachments[1].point;
    const Eigen::Vector2d axis = (q - p).normalized(), mid = (p + q) / 2;
    const Eigen::Matrix2d stretch = Eigen::Matrix2d::Identity() + 0.2 * axis * axis.transpose();
    const Eigen::Matrix2d a = Eigen::Rotation2Dd(50 * CV_PI / 180).toRotationMatrix() * stretch;
    const Eigen::Vector2d t = mid + Eigen::Vector2d(25, 15) - a * mid;
    // Our coordinates put pixel centres at +0.5; warpAffine works on indices.
    const Eigen::Vector2d ti = t + a * Eigen::Vector2d(0.5, 0.5) - Eigen::Vector2d(0.5, 0.5);
    const cv::Matx23d m(a(0, 0), a(0, 1), ti.x(), a(1, 0), a(1, 1), ti.y());
    cv::warpAffine(layer.rgba, c.frame[l], cv::Mat(m), layer.rgba.size(), cv::INTER_LINEAR, cv::BORDER_CONSTANT);
    c.motion[l] = cv::Matx23d(a(0, 0), a(0, 1), t.x(), a(1, 0), a(1, 1), t.y());
    for (const Attachment& at : layer.attachments) c.source.row(at.joint) = at.point.transpose();
  }
  RegistrationParams rigid;
  rigid.affine_start = false;
  const FrameRegistration r0 = register_frame(c.pp, c.frame, {}, c.source, {}, rigid);
  const FrameRegistration r1 = register_frame(c.pp, c.frame, {}, c.source, {});
  for (int l = 0; l < 2; ++l) {
    const double e0 = layer_epe(c, r0, l), e1 = layer_epe(c, r1, l);
    std::cout << "[ layer " << l << " ] EPE rigid start " << e0 << " px, affine start " << e1 << " px\n";
    // Rigid start: 3.6 px before the confidence-weighted push, 2.4 / 1.1 px with it (the flat ellipses no
    // longer slide, but the template length still pulls them back); the affine start is 25-50 x better.
    EXPECT_GT(e0, 1.0);
    EXPECT_LT(e1, 0.1 * e0);
    EXPECT_LT(e1, 1.0);
    // The kept reference: about the true linear part (up to rotation, which the shape matching finds).
    const Eigen::JacobiSVD<Eigen::Matrix2d> svd(r1.reference[l]);
    EXPECT_NEAR(svd.singularValues()[0], 1.2, 0.05);
    EXPECT_NEAR(svd.singularValues()[1], 1.0, 0.05);
  }
}

namespace {

// A textured bar (x in [x0, x1], centred on y = yc) bent into an arc of `angle` radians, curling up: the
// template point (x, y) goes to C + (R + v) (sin phi, cos phi), phi = (x - x0) / R, v = y - yc,
// C = (x0, yc - R), R = (x1 - x0) / angle. Every cell turns by its own angle (0 at x0, `angle` at x1):
// no affine start can express it, the shape matching's per-cell rotation has to.
struct BentBar {
  double x0 = 48, x1 = 208, yc = 128, half = 16, angle = 60 * CV_PI / 180, radius = (208 - 48) / (60 * CV_PI / 180);
  Eigen::Vector2d bend(double x, double y) const {
    const double phi = (x - x0) / radius, v = y - yc;
    return {x0 + (radius + v) * std::sin(phi), yc - radius + (radius + v) * std::cos(phi)};
  }
  Eigen::Vector2d unbend(double px, double py) const {  // the inverse, on the bar's side of C
    const double dx = px - x0, dy = py - (yc - radius);
    return {x0 + radius * std::atan2(dx, dy), yc + std::hypot(dx, dy) - radius};
  }
};

}  // namespace

TEST(Registration, ShapeMatchingFollowsABendWhoseRotationChangesAlongTheLayer) {
  const BentBar bar;
  Puppet p;
  p.width = p.height = 256;
  Layer layer;
  layer.name = "bar";
  layer.rgba = cv::Mat(256, 256, CV_8UC4, cv::Scalar::all(0));
  for (int y = int(bar.yc - bar.half); y < int(bar.yc + bar.half); ++y)
    for (int x = int(bar.x0); x < int(bar.x1); ++x) {
      const double s = 0.65 + 0.35 * std::sin(0.45 * x) * std::sin(0.35 * y);
      layer.rgba.at<cv::Vec4b>(y, x) = cv::Vec4b(cv::saturate_cast<uchar>(210 * s), cv::saturate_cast<uchar>(140 * s),
                                                 cv::saturate_cast<uchar>(70 * s), 255);
    }
  const Eigen::Vector2d ends[2] = {{bar.x0 + 8, bar.yc}, {bar.x1 - 8, bar.yc}};
  for (int e = 0; e < 2; ++e) layer.attachments.push_back({e, ends[e]});
  p.layers.push_back(layer);
  const PreparedPuppet pp = prepare_puppet(p);
  // The painted frame: the template resampled through the inverse bend (pixel centres at +0.5).
  cv::Mat map_x(256, 256, CV_32FC1), map_y(256, 256, CV_32FC1);
  for (int y = 0; y < 256; ++y)
    for (int x = 0; x < 256; ++x) {
      const Eigen::Vector2d t = bar.unbend(x + 0.5, y + 0.5);
      map_x.at<float>(y, x) = float(t.x() - 0.5);
      map_y.at<float>(y, x) = float(t.y() - 0.5);
    }
  cv::Mat frame;
  cv::remap(layer.rgba, frame, map_x, map_y, cv::INTER_LINEAR, cv::BORDER_CONSTANT, cv::Scalar::all(0));
  Points source = Points::Constant(18, 2, std::numeric_limits<double>::quiet_NaN());
  for (int e = 0; e < 2; ++e) source.row(e) = bar.bend(ends[e].x(), ends[e].y()).transpose();  // the true joints
  const FrameRegistration r = register_frame(pp, {frame}, {}, source, {});
  // Endpoint error of the dense map against the analytic bend over the bar's pixels.
  const cv::Mat map = dense_map(pp.meshes[0], r.deformed[0]);
  double sum = 0, worst = 0;
  int n = 0;
  for (int y = 0; y < 256; ++y)
    for (int x = 0; x < 256; ++x) {
      if (layer.rgba.at<cv::Vec4b>(y, x)[3] < 128) continue;
      const cv::Vec2f q = map.at<cv::Vec2f>(y, x);
      const double e = (Eigen::Vector2d(q[0], q[1]) - bar.bend(x + 0.5, y + 0.5)).norm();
      sum += e, worst = std::max(worst, e), ++n;
    }
  std::cout << "[ bent bar ] EPE mean " << sum / n << " px, worst " << worst << " px over " << n << " px\n";
  EXPECT_LT(sum / n, 1.0);
  EXPECT_LT(worst, 4.0);
}

// A layer of the frame: its template moved by the true affine map `a` (template -> frame, our pixel
// convention), which becomes the case's oracle for it; its attachments moved by `a` go into S_o.
void add_moved_layer(Case& c, const Layer& layer, const cv::Matx23d& a) {
  c.motion.push_back(a);
  cv::Matx23d m = a;  // warpAffine works on pixel indices; our coordinates put pixel centres at +0.5
  m(0, 2) += a(0, 0) * 0.5 + a(0, 1) * 0.5 - 0.5;
  m(1, 2) += a(1, 0) * 0.5 + a(1, 1) * 0.5 - 0.5;
  cv::Mat frame;
  cv::warpAffine(layer.rgba, frame, m, layer.rgba.size(), cv::INTER_LINEAR, cv::BORDER_CONSTANT);
  c.frame.push_back(frame);
  for (const Attachment& at : layer.attachments)
    c.source.row(at.joint) = Eigen::Vector2d(a(0, 0) * at.point.x() + a(0, 1) * at.point.y() + a(0, 2),
                                             a(1, 0) * at.point.x() + a(1, 1) * at.point.y() + a(1, 2)).transpose();
}

// The same, the map given as x -> lin x + move.
void add_moved_layer(Case& c, const Layer& layer, const Eigen::Matrix2d& lin, const Eigen::Vector2d& move) {
  add_moved_layer(c, layer, cv::Matx23d(lin(0, 0), lin(0, 1), move.x(), lin(1, 0), lin(1, 1), move.y()));
}

// Cuts the frame's back layer where its front layer covers it (the artist paints only what shows);
// returns the share of the back layer's painted pixels cut away.
double cut_behind(cv::Mat& back, const cv::Mat& front) {
  int covered = 0, painted = 0;
  for (int y = 0; y < back.rows; ++y)
    for (int x = 0; x < back.cols; ++x) {
      cv::Vec4b& b = back.at<cv::Vec4b>(y, x);
      if (b[3] >= 128) ++painted;
      if (front.at<cv::Vec4b>(y, x)[3] >= 128 && b[3] > 0) covered += b[3] >= 128, b = cv::Vec4b(0, 0, 0, 0);
    }
  return static_cast<double>(covered) / painted;
}

// A painted part of a two-layer test puppet: a back one (depth 1) or a front one (depth 0).
Layer part(const char* name, int depth, const cv::Mat& rgba, std::vector<Attachment> attachments) {
  Layer layer;
  layer.name = name;
  layer.depth = depth;
  layer.rgba = rgba;
  layer.attachments = std::move(attachments);
  return layer;
}

const cv::Scalar kFrontBlue(60, 160, 220, 255);  // the colour of the test puppets' front parts

// A 256² test puppet of these parts, and its case with no frame yet (S_o unknown until layers are added).
Case cut_case(std::vector<Layer> layers, std::vector<Junction> junctions = {}) {
  Puppet p;
  p.width = p.height = 256;
  p.layers = std::move(layers);
  p.junctions = std::move(junctions);
  return Case{prepare_puppet(p), {}, {}, Points::Constant(18, 2, std::numeric_limits<double>::quiet_NaN())};
}

TEST(Registration, ALayerCutWhereALayerInFrontCoversItStaysOnItsPaint) {
  // The artist paints only what shows: the back layer of the frame is cut where the front layer covers
  // it (a third of it). Its covered pixels say nothing of it; the registration must place the whole
  // layer (covered part included) where its seen paint and outline say. Oracle: the true motions.
  const cv::Point back_centre(110, 128), front_centre(152, 140);
  const double t = 20 * CV_PI / 180;
  const Eigen::Vector2d along(40 * std::cos(t), 40 * std::sin(t)), at(back_centre.x + 0.5, back_centre.y + 0.5);
  Case c = cut_case({part("back", 1, ellipse_layer(256, back_centre, cv::Size(52, 24), 20, cv::Scalar(200, 120, 60, 255)),
                          {{0, at - along}, {1, at + along}}),
                     part("front", 0, ellipse_layer(256, front_centre, cv::Size(30, 26), 0, kFrontBlue),
                          {{2, Eigen::Vector2d(front_centre.x + 0.5, front_centre.y + 0.5)}})});
  // The figure turned 10 degrees and moved as a whole (the skeleton's scale is the layers' own).
  for (int l = 0; l < 2; ++l) {
    cv::Matx23d a(cv::getRotationMatrix2D(cv::Point2f(back_centre), 10, 1.0));  // on pixel indices: to centres
    a(0, 2) += 5 + 0.5 - a(0, 0) * 0.5 - a(0, 1) * 0.5;
    a(1, 2) += -4 + 0.5 - a(1, 0) * 0.5 - a(1, 1) * 0.5;
    add_moved_layer(c, c.pp.puppet.layers[l], a);
  }
  c.source.col(0).array() += 4, c.source.col(1).array() -= 3;  // S_o a little off
  const double covered = cut_behind(c.frame[0], c.frame[1]);
  std::cout << "[ cut layer ] " << 100.0 * covered << " % of the back layer covered\n";
  ASSERT_GT(covered, 0.2);
  // The affine start alone (no pushes, no shape matching): the cut layer's ECC fit on its seen pixels.
  RegistrationParams start_only;
  start_only.max_iterations = 1;
  start_only.edge_threshold = 1e9;  // no block has an edge: nothing is pushed
  start_only.regularize_passes = start_only.untangle_passes = 0;
  const FrameRegistration s = register_frame(c.pp, c.frame, {}, c.source, {}, start_only);
  const FrameRegistration r = register_frame(c.pp, c.frame, {}, c.source, {});
  const double start_epe = layer_epe(c, s, 0), back_epe = layer_epe(c, r, 0), front_epe = layer_epe(c, r, 1);
  std::cout << "[ cut layer ] EPE back (cut): start " << start_epe << " px, registered " << back_epe << " px; front "
            << front_epe << " px\n";
  // 0.004 px (the truth is rigid); with the frame's alpha blurred over its cut pixels 0.04, an affine fit 0.14
  EXPECT_LT(start_epe, 0.02);
  // 0.03 px; with the front's soft edge read as the layer's outline 0.16, a fixed cost for hidden samples 11 px
  EXPECT_LT(back_epe, 0.15);
  EXPECT_LT(front_epe, 0.5);
}

TEST(Registration, ACutPartWhoseEndLiesUnderTheFrontTakesItsLengthFromThePartJoinedThere) {
  // A limb the artist painted 15 % longer, its far end under the next part in front (cut there): its
  // paint cannot say how long it is, the part joined to it there can. Oracle: the true motions.
  const Eigen::Vector2d hip(68.5, 120.5), knee(164.5, 120.5);
  const cv::Scalar flat(200, 120, 60, 255);
  Case c = cut_case({part("limb", 1, ellipse_layer(256, cv::Point(116, 120), cv::Size(62, 16), 0, flat, false),
                          {{0, hip}, {1, knee}}),
                     part("next", 0, ellipse_layer(256, cv::Point(166, 150), cv::Size(17, 40), 0, kFrontBlue),
                          {{1, knee}, {2, Eigen::Vector2d(166.5, 186.5)}})},
                    {{0, 1, knee, knee}});
  // The limb stretched along its axis about the hip, the next part moved with the knee; all turned 8
  // degrees about the hip.
  const double k = 1.15, turn = 8 * CV_PI / 180;
  const Eigen::Matrix2d rot = Eigen::Rotation2Dd(turn).toRotationMatrix();
  const Eigen::Matrix2d lin[2] = {rot * Eigen::Vector2d(k, 1).asDiagonal(), rot};
  const Eigen::Vector2d knee_to = hip + rot * Eigen::Vector2d(k * (knee - hip).x(), 0);
  const Eigen::Vector2d moves[2] = {hip - lin[0] * hip, knee_to - rot * knee};
  for (int l = 0; l < 2; ++l)
    add_moved_layer(c, c.pp.puppet.layers[l], lin[l], moves[l]);
  const double covered = cut_behind(c.frame[0], c.frame[1]);
  std::cout << "[ hidden end ] " << 100.0 * covered << " % of the limb covered\n";
  ASSERT_GT(covered, 0.1);
  const FrameRegistration r = register_frame(c.pp, c.frame, {}, c.source, {});
  const double limb_epe = layer_epe(c, r, 0), next_epe = layer_epe(c, r, 1);
  // The limb's stretch as the registration found it: its fitted linear part along the true axis.
  const Eigen::Vector2d axis = rot * Eigen::Vector2d(1, 0);
  const double found = (r.reference[0] * Eigen::Vector2d(1, 0)).dot(axis);
  const double width = (r.reference[0] * Eigen::Vector2d(0, 1)).dot(rot * Eigen::Vector2d(0, 1));
  std::cout << "[ hidden end ] EPE limb " << limb_epe << " px, next " << next_epe << " px; stretch " << found
            << " across " << width << " (true " << k << "), junction held " << r.junction_held[0] << "\n";
  // 0.29 px, stretch 1.150, across 0.999; without the stretch to the hidden end 1.07 px, 1.102 and 1.102
  // (the start's scale, one for the whole part); without the width candidates across 1.102
  EXPECT_TRUE(r.junction_held[0]);
  EXPECT_NEAR(found, k, 0.02);
  EXPECT_NEAR(width, 1.0, 0.03);
  EXPECT_LT(limb_epe, 0.5);
  EXPECT_LT(next_epe, 0.5);
}

TEST(Registration, AFlatCutLimbTakesItsLengthFromTheSliverOfItsEndThatShows) {
  // A flat-painted limb the artist painted 8 % longer than its skeleton says, its far end under a part in
  // front that is not joined to it, a sliver of that end's outline showing beside it: no texture and no
  // junction can say the length, the sliver can. Oracle: the true motions.
  const Eigen::Vector2d hip(54.5, 120.5), knee(178.5, 120.5);
  Case c = cut_case({part("limb", 1, ellipse_layer(256, cv::Point(116, 120), cv::Size(66, 18), 0, cv::Scalar(200, 120, 60, 255), false),
                          {{0, hip}, {1, knee}}),
                     part("front", 0, ellipse_layer(256, cv::Point(176, 136), cv::Size(24, 22), 0, kFrontBlue),
                          {{2, Eigen::Vector2d(176.5, 136.5)}})});
  const double k = 1.08, turn = 6 * CV_PI / 180;
  const Eigen::Matrix2d rot = Eigen::Rotation2Dd(turn).toRotationMatrix(), lin = rot * Eigen::Vector2d(k, 1).asDiagonal();
  const Eigen::Vector2d move = hip - lin * hip + Eigen::Vector2d(4, -3);
  add_moved_layer(c, c.pp.puppet.layers[0], lin, move);
  // The front part goes with the painted end; the skeleton keeps the limb's own length.
  const Eigen::Vector2d at = c.pp.puppet.layers[1].attachments[0].point, to = lin * at + move;
  add_moved_layer(c, c.pp.puppet.layers[1], rot, to - rot * at);
  c.source.row(1) = (rot * (knee - hip) + hip + Eigen::Vector2d(4, -3)).transpose();
  const double covered = cut_behind(c.frame[0], c.frame[1]);
  std::cout << "[ end sliver ] " << 100.0 * covered << " % of the limb covered\n";
  ASSERT_GT(covered, 0.1);
  const Eigen::Vector2d axis = rot * Eigen::Vector2d(1, 0);
  const FrameRegistration r = register_frame(c.pp, c.frame, {}, c.source, {});
  const double found = (r.reference[0] * Eigen::Vector2d(1, 0)).dot(axis), limb_epe = layer_epe(c, r, 0);
  std::cout << "[ end sliver ] EPE limb " << limb_epe << " px, its reference stretch " << found << " (true " << k << ")\n";
  // 0.47 px, stretch 1.065; without the outline's stretch (RegistrationParams::outline_stretch) 1.51 px,
  // 1.045 (the figure's scale)
  EXPECT_NEAR(found, k, 0.02);
  EXPECT_LT(limb_epe, 0.8);
}

TEST(Registration, TheHiddenPartOfACutLayerFollowsTheStretchOfItsSeenPart) {
  // A textured part painted 15 % longer along its axis, a quarter of it under a layer in front (cut
  // there), no junction: what the frame shows of it says how it is stretched, and its shape matching must
  // take that stretch, not the rigid shape of its start. Oracle: the true motions.
  const cv::Point centre(120, 128);
  Case c = cut_case({part("back", 1, ellipse_layer(256, centre, cv::Size(70, 22), 0, cv::Scalar(200, 120, 60, 255)),
                          {{0, Eigen::Vector2d(60.5, 128.5)}, {1, Eigen::Vector2d(180.5, 128.5)}}),
                     part("front", 0, ellipse_layer(256, cv::Point(172, 128), cv::Size(30, 40), 0, kFrontBlue),
                          {{2, Eigen::Vector2d(172.5, 128.5)}})});
  const Eigen::Vector2d o(centre.x + 0.5, centre.y + 0.5);
  const Eigen::Matrix2d lin[2] = {Eigen::Vector2d(1.15, 1).asDiagonal(), Eigen::Matrix2d::Identity()};
  const Eigen::Vector2d moves[2] = {o - lin[0] * o + Eigen::Vector2d(-4, 3), Eigen::Vector2d(8, 3)};
  for (int l = 0; l < 2; ++l)
    add_moved_layer(c, c.pp.puppet.layers[l], lin[l], moves[l]);
  const double covered = cut_behind(c.frame[0], c.frame[1]);
  std::cout << "[ seen stretch ] " << 100.0 * covered << " % of the back layer covered\n";
  ASSERT_GT(covered, 0.2);
  RegistrationParams no_texture_length;  // the shape matching's own way to the stretch (the start's is below)
  no_texture_length.texture_stretch = false;
  const FrameRegistration r = register_frame(c.pp, c.frame, {}, c.source, {}, no_texture_length);
  const double found = (r.reference[0] * Eigen::Vector2d(1, 0)).x();
  const double back_epe = layer_epe(c, r, 0);
  std::cout << "[ seen stretch ] EPE back " << back_epe << " px, its reference stretch " << found << " (true 1.15)\n";
  // 1.124 and 1.38 px; with the start's rigid shape kept as the reference 1.060 and 1.64 px
  EXPECT_GT(found, 1.11);
  EXPECT_LT(back_epe, 1.5);
}

TEST(Registration, ATexturedPartCutAtBothEndsTakesItsLengthFromItsPaint) {
  // A textured part the artist painted 12 % shorter, both its ends under layers in front (cut there), no
  // junction: its outline cannot say how long it is, the texture it shows can. Oracle: the true motions.
  const cv::Point centre(128, 128);
  const cv::Scalar green(80, 200, 90, 255);
  Case c = cut_case({part("middle", 1, ellipse_layer(256, centre, cv::Size(84, 22), 0, cv::Scalar(200, 120, 60, 255)),
                          {{0, Eigen::Vector2d(60.5, 128.5)}, {1, Eigen::Vector2d(196.5, 128.5)}}),
                     part("left", 0, ellipse_layer(256, cv::Point(56, 128), cv::Size(30, 36), 0, kFrontBlue),
                          {{2, Eigen::Vector2d(56.5, 128.5)}}),
                     part("right", 0, ellipse_layer(256, cv::Point(200, 128), cv::Size(30, 36), 0, green),
                          {{3, Eigen::Vector2d(200.5, 128.5)}})});
  const double k = 0.88, turn = 6 * CV_PI / 180;
  const Eigen::Vector2d o(centre.x + 0.5, centre.y + 0.5);
  const Eigen::Matrix2d rot = Eigen::Rotation2Dd(turn).toRotationMatrix(), lin = rot * Eigen::Vector2d(k, 1).asDiagonal();
  const Eigen::Vector2d move = o - lin * o + Eigen::Vector2d(3, -2);
  add_moved_layer(c, c.pp.puppet.layers[0], lin, move);
  for (int l = 1; l < 3; ++l) {  // the front parts go with the middle's ends
    const Eigen::Vector2d at = c.pp.puppet.layers[l].attachments[0].point, to = lin * at + move;
    add_moved_layer(c, c.pp.puppet.layers[l], rot, to - rot * at);
  }
  const double covered = cut_behind(c.frame[0], c.frame[1]) + cut_behind(c.frame[0], c.frame[2]);
  std::cout << "[ painted length ] " << 100.0 * covered << " % of the middle covered\n";
  ASSERT_GT(covered, 0.2);
  const FrameRegistration r = register_frame(c.pp, c.frame, {}, c.source, {});
  const double found = (r.reference[0] * Eigen::Vector2d(1, 0)).dot(rot * Eigen::Vector2d(1, 0));
  const double middle_epe = layer_epe(c, r, 0);
  std::cout << "[ painted length ] EPE middle " << middle_epe << " px, its reference stretch " << found << " (true " << k << ")\n";
  // 0.10 px, stretch 0.884; without the texture's stretch (RegistrationParams::texture_stretch) 1.63 px, 0.914
  EXPECT_NEAR(found, k, 0.02);
  EXPECT_LT(middle_epe, 1.0);
}
