#include "toonsynth/render.hpp"

#include <Eigen/Dense>
#include <Eigen/Geometry>
#include <cmath>
#include <limits>
#include <map>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <string>

namespace toonsynth {
namespace {

std::invalid_argument bad(const std::string& name, const std::string& what) {
  return std::invalid_argument(name + ": " + what);
}

std::string layer_name(int l) { return "layers[" + std::to_string(l) + "]"; }

bool finite_row(const MeshVertices& m, int r) { return r >= 0 && r < m.rows() && m.row(r).allFinite(); }

// Straight RGBA texel as premultiplied float, zero outside the image.
inline cv::Vec4f premultiplied_texel(const cv::Mat& tex, int i, int j) {
  if (i < 0 || j < 0 || i >= tex.rows || j >= tex.cols) return cv::Vec4f(0, 0, 0, 0);
  cv::Vec4f p;
  if (tex.depth() == CV_8U) {
    const cv::Vec4b q = tex.ptr<cv::Vec4b>(i)[j];
    p = cv::Vec4f(q[0], q[1], q[2], q[3]) * (1.0f / 255.0f);
  } else {
    p = tex.ptr<cv::Vec4f>(i)[j];
  }
  return cv::Vec4f(p[0] * p[3], p[1] * p[3], p[2] * p[3], p[3]);
}

inline float texel_alpha(const cv::Mat& tex, int i, int j) {
  if (i < 0 || j < 0 || i >= tex.rows || j >= tex.cols) return 0.0f;
  return tex.depth() == CV_8U ? tex.ptr<cv::Vec4b>(i)[j][3] * (1.0f / 255.0f) : tex.ptr<cv::Vec4f>(i)[j][3];
}

// Bilinear premultiplied sample of an image whose pixel (0, 0) sits at `origin` (template or frame
// pixels; centres at +0.5); zero outside.
inline cv::Vec4f sample_premultiplied(const cv::Mat& img, cv::Point origin, double x, double y) {
  const double fx = x - origin.x - 0.5, fy = y - origin.y - 0.5;
  const int j = static_cast<int>(std::floor(fx)), i = static_cast<int>(std::floor(fy));
  const float ax = static_cast<float>(fx - j), ay = static_cast<float>(fy - i);
  if (img.depth() == CV_8U && i >= 0 && j >= 0 && i + 1 < img.rows && j + 1 < img.cols) {
    // The usual case, all four texels inside an 8-bit painted layer: one bounds test, no branches.
    const uchar* p0 = img.ptr<uchar>(i) + 4 * j;
    const uchar* p1 = p0 + img.step[0];
    const float w00 = (1 - ax) * (1 - ay) * (1.0f / 255.0f), w01 = ax * (1 - ay) * (1.0f / 255.0f);
    const float w10 = (1 - ax) * ay * (1.0f / 255.0f), w11 = ax * ay * (1.0f / 255.0f);
    const float a00 = w00 * p0[3], a01 = w01 * p0[7], a10 = w10 * p1[3], a11 = w11 * p1[7];
    cv::Vec4f out;
    for (int c = 0; c < 3; ++c)
      out[c] = (a00 * p0[c] + a01 * p0[4 + c] + a10 * p1[c] + a11 * p1[4 + c]) * (1.0f / 255.0f);
    out[3] = a00 + a01 + a10 + a11;
    return out;
  }
  return (premultiplied_texel(img, i, j) * (1 - ax) + premultiplied_texel(img, i, j + 1) * ax) * (1 - ay) +
         (premultiplied_texel(img, i + 1, j) * (1 - ax) + premultiplied_texel(img, i + 1, j + 1) * ax) * ay;
}

// Opaque stays exactly opaque (the weights sum to 1 only up to rounding), so nothing under an opaque
// layer leaks into its pixels.
inline cv::Vec4f snap_opaque(const cv::Vec4f& p) {
  return p[3] > 1 - 1e-5f ? cv::Vec4f(p[0] / p[3], p[1] / p[3], p[2] / p[3], 1.0f) : p;
}

inline cv::Vec2f field_texel(const cv::Mat& f, int i, int j) {
  if (i < 0 || j < 0 || i >= f.rows || j >= f.cols) return cv::Vec2f(0, 0);
  const cv::Vec2f v = f.ptr<cv::Vec2f>(i)[j];
  return (std::isfinite(v[0]) && std::isfinite(v[1])) ? v : cv::Vec2f(0, 0);
}

Eigen::Vector2d sample_field(const cv::Mat& f, cv::Point origin, const Eigen::Vector2d& p) {
  const double fx = p.x() - origin.x - 0.5, fy = p.y() - origin.y - 0.5;
  const int j = static_cast<int>(std::floor(fx)), i = static_cast<int>(std::floor(fy));
  const float ax = static_cast<float>(fx - j), ay = static_cast<float>(fy - i);
  const cv::Vec2f v = (field_texel(f, i, j) * (1 - ax) + field_texel(f, i, j + 1) * ax) * (1 - ay) +
                      (field_texel(f, i + 1, j) * (1 - ax) + field_texel(f, i + 1, j + 1) * ax) * ay;
  return Eigen::Vector2d(v[0], v[1]);
}

void check_rgba(const cv::Mat& m, const std::string& name) {
  if (m.type() != CV_8UC4 && m.type() != CV_32FC4) throw bad(name, "must be H x W x 4 RGBA, uint8 or float32");
}

void check_sublabel_range(const cv::Mat& sublabels, const std::string& name) {
  if (sublabels.empty()) return;
  double lo, hi;
  cv::minMaxLoc(sublabels, &lo, &hi);
  if (hi > 14) throw bad(name, "sub-label " + std::to_string(int(hi)) + " outside 0..14 (label palette)");
}

cv::Rect mesh_roi(const MeshVertices& v, cv::Size canvas, int margin) {
  const Eigen::RowVector2d lo = v.colwise().minCoeff(), hi = v.colwise().maxCoeff();
  cv::Rect r(cv::Point(int(std::floor(lo.x())) - margin, int(std::floor(lo.y())) - margin),
             cv::Point(int(std::ceil(hi.x())) + margin, int(std::ceil(hi.y())) + margin));
  return r & cv::Rect(cv::Point(0, 0), canvas);
}

}  // namespace

int label_id(int layer, int sublabel) {
  if (layer < 0 || layer > 31) throw bad("layer", "index " + std::to_string(layer) + " outside 0..31 (label palette)");
  if (sublabel < 0 || sublabel > 14)
    throw bad("sublabels", "value " + std::to_string(sublabel) + " outside 0..14 (label palette)");
  return 1 + 16 * layer + sublabel;
}

Similarity2 layer_frame(const std::vector<LayerAttachment>& attachments, const MeshVertices& template_joints,
                        const MeshVertices& joints, const std::vector<int>& parents, bool allow_scale) {
  if (attachments.empty()) throw bad("attachments", "a layer needs at least one attached joint");
  const int nj = static_cast<int>(template_joints.rows());
  if (joints.rows() != nj) throw bad("joints", "has " + std::to_string(joints.rows()) + " joints, the puppet has " + std::to_string(nj));
  std::vector<Eigen::Vector2d> from, to;
  for (const auto& a : attachments) {
    if (a.joint < 0 || a.joint >= nj) throw bad("attachments", "joint " + std::to_string(a.joint) + " out of range");
    if (!finite_row(joints, a.joint)) throw bad("joints", "attached joint " + std::to_string(a.joint) + " is NaN");
    from.push_back(a.point);
    to.push_back(joints.row(a.joint).transpose());
  }
  if (attachments.size() == 1) {
    // One attachment gives no direction: borrow the bone to the parent (or to a child at the root).
    const int j = attachments[0].joint;
    int helper = (j < int(parents.size())) ? parents[j] : -1;
    if (!(finite_row(template_joints, helper) && finite_row(joints, helper))) {
      helper = -1;
      for (int c = 0; c < nj && c < int(parents.size()); ++c)
        if (parents[c] == j && finite_row(template_joints, c) && finite_row(joints, c)) {
          helper = c;
          break;
        }
    }
    if (helper >= 0) {
      from.push_back(template_joints.row(helper).transpose() - template_joints.row(j).transpose() + attachments[0].point);
      to.push_back(joints.row(helper).transpose());
    }
  }
  MeshVertices f(from.size(), 2), t(to.size(), 2);
  for (size_t i = 0; i < from.size(); ++i) {
    f.row(i) = from[i].transpose();
    t.row(i) = to[i].transpose();
  }
  return fit_similarity(f, t, allow_scale);
}

PuppetPoser::PuppetPoser(std::vector<PuppetLayer> layers, std::vector<LayerJunction> junctions,
                         MeshVertices template_joints, std::vector<int> parents, PoseOptions options)
    : layers_(std::move(layers)),
      junctions_(std::move(junctions)),
      template_joints_(std::move(template_joints)),
      parents_(std::move(parents)),
      options_(options) {
  if (layers_.empty()) throw bad("layers", "the puppet has no layers");
  if (layers_.size() > 32) throw bad("layers", "at most 32 layers (label palette), got " + std::to_string(layers_.size()));
  if (int(parents_.size()) != template_joints_.rows())
    throw bad("parents", "has " + std::to_string(parents_.size()) + " entries for " +
                             std::to_string(template_joints_.rows()) + " template joints");
  if (options_.iterations < 0) throw bad("iterations", "must be >= 0");
  const int nl = num_layers();
  layers_data_.reserve(nl);
  for (int l = 0; l < nl; ++l) {
    const PuppetLayer& layer = layers_[l];
    if (layer.attachments.empty()) throw bad(layer_name(l), "has no attachments (pin it to at least one joint)");
    for (const auto& a : layer.attachments)
      if (a.joint < 0 || a.joint >= template_joints_.rows())
        throw bad(layer_name(l), "attached to joint " + std::to_string(a.joint) + ", the skeleton has " +
                                     std::to_string(template_joints_.rows()));
    check_rgba(layer.texture, layer_name(l) + ".texture");
    if (!layer.sublabels.empty() && (layer.sublabels.type() != CV_8UC1 || layer.sublabels.size() != layer.texture.size()))
      throw bad(layer_name(l) + ".sublabels", "must be uint8 H x W, the size of the texture");
    check_sublabel_range(layer.sublabels, layer_name(l) + ".sublabels");
    try {
      layers_data_.push_back(LayerData{BlendSolver(layer.rest, layer.triangles), {}, {}, 0, 0, 0});
    } catch (const std::invalid_argument& e) {
      throw bad(layer_name(l), e.what());
    }
    LayerData& d = layers_data_.back();
    for (const auto& a : layer.attachments) {
      auto [t, w] = d.solver.locate(a.point);
      d.attachment.push_back({t, w});
    }
  }
  for (size_t j = 0; j < junctions_.size(); ++j) {
    const LayerJunction& jn = junctions_[j];
    if (jn.layer_a < 0 || jn.layer_a >= nl || jn.layer_b < 0 || jn.layer_b >= nl || jn.layer_a == jn.layer_b)
      throw bad("junctions[" + std::to_string(j) + "]", "must join two different existing layers");
    auto [ta, wa] = layers_data_[jn.layer_a].solver.locate(jn.point_a);
    auto [tb, wb] = layers_data_[jn.layer_b].solver.locate(jn.point_b);
    junction_constraints_.push_back({{ta, wa}, {tb, wb}});
  }
  // Pose system per layer: L + soft constraint rows (+ a tiny proximal term for unconstrained parts).
  for (int l = 0; l < nl; ++l) {
    LayerData& d = layers_data_[l];
    const MeshTriangles& tri = layers_[l].triangles;
    Eigen::SparseMatrix<double> system = d.solver.laplacian();
    const int nv = static_cast<int>(system.rows());
    const double mean_diag = system.diagonal().sum() / nv;
    d.attachment_lambda = options_.attachment_weight * mean_diag;
    d.junction_lambda = options_.junction_weight * mean_diag;
    d.regularisation = 1e-9 * mean_diag;
    auto add = [&](const Constraint& c, double lambda) {
      for (int a = 0; a < 3; ++a)
        for (int b = 0; b < 3; ++b)
          system.coeffRef(tri(c.triangle, a), tri(c.triangle, b)) += lambda * c.weights[a] * c.weights[b];
    };
    for (const auto& c : d.attachment) add(c, d.attachment_lambda);
    for (size_t j = 0; j < junctions_.size(); ++j) {
      if (junctions_[j].layer_a == l) add(junction_constraints_[j].first, d.junction_lambda);
      if (junctions_[j].layer_b == l) add(junction_constraints_[j].second, d.junction_lambda);
    }
    for (int v = 0; v < nv; ++v) system.coeffRef(v, v) += d.regularisation;
    auto factor = std::make_shared<Eigen::SimplicialLLT<Eigen::SparseMatrix<double>>>(system);
    d.factor = factor;
    if (factor->info() != Eigen::Success) throw std::runtime_error(layer_name(l) + ": pose system factorisation failed");
  }
}

Similarity2 PuppetPoser::to_local(int l, const MeshVertices& joints) const {
  return layer_frame(layers_[l].attachments, template_joints_, joints, parents_, options_.allow_scale).inverse();
}

Eigen::Vector2d PuppetPoser::point_on(int l, const Constraint& c, const MeshVertices& v) const {
  const MeshTriangles& tri = layers_[l].triangles;
  Eigen::Vector2d p = Eigen::Vector2d::Zero();
  for (int k = 0; k < 3; ++k) p += c.weights[k] * v.row(tri(c.triangle, k)).transpose();
  return p;
}

PoseOffsets PuppetPoser::blend_offsets(const std::vector<std::vector<MeshVertices>>& meshes,
                                       const std::vector<MeshVertices>& source_joints,
                                       const std::vector<double>& weights) const {
  const int nl = num_layers();
  const size_t ne = weights.size();
  if (int(meshes.size()) != nl) throw bad("meshes", "needs one list per layer");
  if (source_joints.size() != ne) throw bad("source_joints", "needs one skeleton per weight");
  PoseOffsets out;
  out.attachments.resize(nl);
  std::vector<std::vector<Eigen::Matrix2d>> linear(nl);  // to_local without its translation, [layer][k]
  for (int l = 0; l < nl; ++l) {
    if (meshes[l].size() != ne) throw bad("meshes[" + std::to_string(l) + "]", "needs one mesh per weight");
    for (size_t k = 0; k < ne; ++k) {
      const Similarity2 f = to_local(l, source_joints[k]);
      linear[l].push_back(f.scale * Eigen::Rotation2Dd(f.angle).toRotationMatrix());
      if (meshes[l][k].rows() != layers_[l].rest.rows()) throw bad("meshes", "vertex count differs from the layer");
    }
    for (size_t a = 0; a < layers_[l].attachments.size(); ++a) {
      Eigen::Vector2d sum = Eigen::Vector2d::Zero();
      const int j = layers_[l].attachments[a].joint;
      for (size_t k = 0; k < ne; ++k) {
        if (!finite_row(source_joints[k], j)) continue;
        const Eigen::Vector2d p = point_on(l, layers_data_[l].attachment[a], meshes[l][k]);
        sum += weights[k] * (linear[l][k] * (p - source_joints[k].row(j).transpose()));
      }
      out.attachments[l].push_back(sum);
    }
  }
  for (size_t j = 0; j < junctions_.size(); ++j) {
    const int la = junctions_[j].layer_a, lb = junctions_[j].layer_b;
    Eigen::Vector2d sum = Eigen::Vector2d::Zero();
    for (size_t k = 0; k < ne; ++k)
      sum += weights[k] * (linear[la][k] * (point_on(la, junction_constraints_[j].first, meshes[la][k]) -
                                            point_on(lb, junction_constraints_[j].second, meshes[lb][k])));
    out.junctions.push_back(sum);
  }
  return out;
}

std::vector<MeshVertices> PuppetPoser::pose(const std::vector<MeshVertices>& local,
                                            const MeshVertices& target_joints, const PoseOffsets* offsets) const {
  const int nl = num_layers();
  if (int(local.size()) != nl)
    throw bad("local", "has " + std::to_string(local.size()) + " meshes for " + std::to_string(nl) + " layers");
  for (int l = 0; l < nl; ++l)
    if (local[l].rows() != layers_[l].rest.rows() || !local[l].allFinite())
      throw bad("local[" + std::to_string(l) + "]", "must be a finite mesh with the layer's " +
                                                        std::to_string(layers_[l].rest.rows()) + " vertices");
  if (offsets && (int(offsets->attachments.size()) != nl || offsets->junctions.size() != junctions_.size()))
    throw bad("offsets", "need one entry per layer attachment and per junction");
  std::vector<MeshVertices> v(nl);
  std::vector<std::vector<Eigen::Matrix2d>> shape(nl);
  std::vector<Eigen::Matrix2d> frame_linear(nl);  // bone frame on the target skeleton, without translation
  for (int l = 0; l < nl; ++l) {
    const Similarity2 f = layer_frame(layers_[l].attachments, template_joints_, target_joints, parents_, options_.allow_scale);
    v[l] = f.apply(local[l]);
    frame_linear[l] = f.scale * Eigen::Rotation2Dd(f.angle).toRotationMatrix();
    shape[l] = layers_data_[l].solver.gradients(local[l]);
  }
  // Attachment targets: the joint, plus the examples' offset turned with the layer's bone frame.
  std::vector<std::vector<Eigen::Vector2d>> attach(nl);
  for (int l = 0; l < nl; ++l)
    for (size_t a = 0; a < layers_[l].attachments.size(); ++a) {
      Eigen::Vector2d t = target_joints.row(layers_[l].attachments[a].joint).transpose();
      if (offsets) t += frame_linear[l] * offsets->attachments[l].at(a);
      attach[l].push_back(t);
    }
  std::vector<Eigen::Vector2d> gap(junctions_.size(), Eigen::Vector2d::Zero());
  if (offsets)
    for (size_t j = 0; j < junctions_.size(); ++j) gap[j] = frame_linear[junctions_[j].layer_a] * offsets->junctions[j];
  for (int it = 0; it < options_.iterations; ++it) {
    // Junction targets from the previous iterate (Jacobi style: independent of the layer order).
    std::vector<Eigen::Vector2d> mid(junctions_.size());
    for (size_t j = 0; j < junctions_.size(); ++j)
      mid[j] = 0.5 * (point_on(junctions_[j].layer_a, junction_constraints_[j].first, v[junctions_[j].layer_a]) +
                      point_on(junctions_[j].layer_b, junction_constraints_[j].second, v[junctions_[j].layer_b]));
    // Serial: a layer's solve takes ~0.1 ms, less than an OpenMP barrier on a busy machine.
    for (int l = 0; l < nl; ++l) {
      const LayerData& d = layers_data_[l];
      const MeshTriangles& tri = layers_[l].triangles;
      // Local step: per triangle the rotation that best maps the kept shape onto the current one.
      std::vector<Eigen::Matrix2d> current = d.solver.gradients(v[l]);
      for (size_t t = 0; t < current.size(); ++t) {
        const Eigen::Matrix2d m = current[t] * shape[l][t].transpose();
        const double angle = std::atan2(m(1, 0) - m(0, 1), m(0, 0) + m(1, 1));
        Eigen::Matrix2d r;
        r << std::cos(angle), -std::sin(angle), std::sin(angle), std::cos(angle);
        current[t] = r * shape[l][t];
      }
      // Global step with the soft constraints on the right-hand side.
      Eigen::MatrixXd rhs = d.solver.gradient_rhs(current) + d.regularisation * Eigen::MatrixXd(v[l]);
      auto pull = [&](const Constraint& c, double lambda, const Eigen::Vector2d& target) {
        for (int k = 0; k < 3; ++k) rhs.row(tri(c.triangle, k)) += lambda * c.weights[k] * target.transpose();
      };
      for (size_t a = 0; a < d.attachment.size(); ++a) pull(d.attachment[a], d.attachment_lambda, attach[l][a]);
      for (size_t j = 0; j < junctions_.size(); ++j) {
        if (junctions_[j].layer_a == l) pull(junction_constraints_[j].first, d.junction_lambda, mid[j] + 0.5 * gap[j]);
        if (junctions_[j].layer_b == l) pull(junction_constraints_[j].second, d.junction_lambda, mid[j] - 0.5 * gap[j]);
      }
      v[l] = MeshVertices(Eigen::MatrixXd(d.factor->solve(rhs)));
    }
  }
  return v;
}

namespace {

// Which rest triangle holds a template point: an id image of the rest mesh at pixel resolution
// (first triangle in mesh order per pixel centre), checked with exact barycentrics around the pixel.
// Off the mesh, up to kReach px away, a point takes the affine map of the nearest triangle: the
// residual and the layer crop reach a little past the lattice, and painted pixels there would
// otherwise be holes in every render of the layer.
class TriangleLocator {
 public:
  static constexpr int kReach = 32;
  TriangleLocator(const MeshVertices& rest, const MeshTriangles& triangles) : rest_(rest), tri_(triangles) {
    const Eigen::RowVector2d lo = rest.colwise().minCoeff(), hi = rest.colwise().maxCoeff();
    box_ = cv::Rect(cv::Point(int(std::floor(lo.x())) - 1 - kReach, int(std::floor(lo.y())) - 1 - kReach),
                    cv::Point(int(std::ceil(hi.x())) + 2 + kReach, int(std::ceil(hi.y())) + 2 + kReach));
    ids_.create(box_.size(), CV_32SC1);
    ids_.setTo(cv::Scalar(-1));
    inverse_.resize(triangles.rows());
    for (Eigen::Index t = 0; t < triangles.rows(); ++t) {
      const Eigen::Vector2d p0 = rest.row(triangles(t, 0)).transpose();
      Eigen::Matrix2d e;
      e.col(0) = rest.row(triangles(t, 1)).transpose() - p0;
      e.col(1) = rest.row(triangles(t, 2)).transpose() - p0;
      inverse_[t] = std::abs(e.determinant()) < 1e-12 ? Eigen::Matrix2d::Zero() : Eigen::Matrix2d(e.inverse());
      if (inverse_[t].isZero()) continue;
      double x0 = p0.x(), x1 = p0.x(), y0 = p0.y(), y1 = p0.y();
      for (int k = 1; k < 3; ++k) {
        x0 = std::min(x0, rest(triangles(t, k), 0)), x1 = std::max(x1, rest(triangles(t, k), 0));
        y0 = std::min(y0, rest(triangles(t, k), 1)), y1 = std::max(y1, rest(triangles(t, k), 1));
      }
      for (int i = int(std::floor(y0 - 0.5)); i <= int(std::ceil(y1 - 0.5)); ++i)
        for (int j = int(std::floor(x0 - 0.5)); j <= int(std::ceil(x1 - 0.5)); ++j) {
          const int r = i - box_.y, c = j - box_.x;
          if (r < 0 || c < 0 || r >= ids_.rows || c >= ids_.cols || ids_.at<int>(r, c) >= 0) continue;
          Eigen::Vector3d w;
          weights(int(t), Eigen::Vector2d(j + 0.5, i + 0.5), w);
          if (w.minCoeff() >= -1e-9) ids_.at<int>(r, c) = int(t);
        }
    }
    // The nearest covered pixel's triangle for every other pixel (distance transform with pixel labels).
    cv::Mat outside = ids_ < 0, dist, labels;
    cv::distanceTransform(outside, dist, labels, cv::DIST_L2, cv::DIST_MASK_5, cv::DIST_LABEL_PIXEL);
    std::vector<int> triangle_of_label(size_t(box_.area()) + 1, -1);
    for (int r = 0; r < ids_.rows; ++r)
      for (int c = 0; c < ids_.cols; ++c)
        if (ids_.at<int>(r, c) >= 0) triangle_of_label[labels.at<int>(r, c)] = ids_.at<int>(r, c);
    nearest_.create(ids_.size(), CV_32SC1);
    for (int r = 0; r < ids_.rows; ++r)
      for (int c = 0; c < ids_.cols; ++c)
        nearest_.at<int>(r, c) = dist.at<float>(r, c) <= kReach ? triangle_of_label[labels.at<int>(r, c)] : -1;
  }

  // The triangle holding p (or, off the mesh, the nearest triangle with its affine map extended) and
  // p's barycentric weights in it; false when no triangle is within kReach px.
  bool locate(const Eigen::Vector2d& p, int& triangle, Eigen::Vector3d& w) const {
    const int c0 = int(std::floor(p.x())) - box_.x, r0 = int(std::floor(p.y())) - box_.y;
    int fallback = -1;
    double fallback_score = -std::numeric_limits<double>::infinity();
    static const int order[9][2] = {{0, 0}, {0, -1}, {0, 1}, {-1, 0}, {1, 0}, {-1, -1}, {-1, 1}, {1, -1}, {1, 1}};
    for (const auto& o : order) {
      const int r = r0 + o[0], c = c0 + o[1];
      if (r < 0 || c < 0 || r >= ids_.rows || c >= ids_.cols) continue;
      const int t = ids_.at<int>(r, c);
      if (t < 0) continue;
      Eigen::Vector3d b;
      weights(t, p, b);
      if (b.minCoeff() >= -1e-9) {
        triangle = t, w = b;
        return true;
      }
      if (b.minCoeff() > fallback_score) fallback_score = b.minCoeff(), fallback = t;
    }
    if (fallback < 0 && r0 >= 0 && c0 >= 0 && r0 < nearest_.rows && c0 < nearest_.cols) fallback = nearest_.at<int>(r0, c0);
    if (fallback < 0) return false;
    triangle = fallback;
    weights(fallback, p, w);
    return true;
  }

 private:
  void weights(int t, const Eigen::Vector2d& p, Eigen::Vector3d& w) const {
    const Eigen::Vector2d b = inverse_[t] * (p - rest_.row(tri_(t, 0)).transpose());
    w = Eigen::Vector3d(1 - b.x() - b.y(), b.x(), b.y());
  }
  const MeshVertices& rest_;
  const MeshTriangles& tri_;
  std::vector<Eigen::Matrix2d> inverse_;
  cv::Rect box_;
  cv::Mat ids_;      // the triangle holding each pixel centre, -1 off the mesh
  cv::Mat nearest_;  // the nearest triangle within kReach px, -1 beyond
};

void composed_map_into(const TriangleLocator& locator, const MeshTriangles& triangles, const MeshVertices& deformed,
                       cv::Rect grid, const cv::Mat& field, cv::Point field_origin, cv::Mat& out) {
  out.create(grid.size(), CV_32FC2);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  for (int i = 0; i < grid.height; ++i) {
    cv::Vec2f* o = out.ptr<cv::Vec2f>(i);
    for (int j = 0; j < grid.width; ++j) {
      Eigen::Vector2d x(grid.x + j + 0.5, grid.y + i + 0.5);
      if (!field.empty()) x += sample_field(field, field_origin, x);
      int t;
      Eigen::Vector3d w;
      if (!locator.locate(x, t, w)) {
        o[j] = cv::Vec2f(nan, nan);
        continue;
      }
      const Eigen::Vector2d y = w[0] * deformed.row(triangles(t, 0)).transpose() +
                                w[1] * deformed.row(triangles(t, 1)).transpose() +
                                w[2] * deformed.row(triangles(t, 2)).transpose();
      o[j] = cv::Vec2f(float(y.x()), float(y.y()));
    }
  }
}

void check_mesh(const MeshVertices& rest, const MeshTriangles& triangles, const MeshVertices& deformed,
                const std::string& name) {
  if (deformed.rows() != rest.rows() || !deformed.allFinite())
    throw bad(name, "posed mesh must be finite with the rest mesh's " + std::to_string(rest.rows()) + " vertices");
  for (Eigen::Index t = 0; t < triangles.rows(); ++t)
    for (int k = 0; k < 3; ++k)
      if (triangles(t, k) < 0 || triangles(t, k) >= rest.rows()) throw bad(name, "triangle index out of range");
}

// Integral image (CV_32S, one row and column larger) of an RGBA image's pixels with alpha > 0.
cv::Mat painted_pixel_sum(const cv::Mat& rgba) {
  cv::Mat alpha, sum;
  cv::extractChannel(rgba, alpha, 3);
  cv::integral(alpha > 0, sum, CV_32S);
  return sum;
}

// One layer drawn into its own buffer over `box` (output pixels): premultiplied colour and label.
struct LayerImage {
  cv::Rect box;
  cv::Mat rgba;    // CV_32FC4 premultiplied
  cv::Mat labels;  // CV_32SC1
};

void draw_layer(const LayerDraw& L, cv::Size size, LayerImage& img) {
  const MeshTriangles& tri = *L.triangles;
  const cv::Rect grid = L.grid.empty() ? mesh_roi(*L.rest, cv::Size(1 << 20, 1 << 20), 1) : L.grid;
  const TriangleLocator locator(*L.rest, tri);
  cv::Mat map;
  composed_map_into(locator, tri, L.posed, grid, L.residual, L.residual_origin, map);
  // Output box of the moved grid.
  double x0 = 1e300, y0 = 1e300, x1 = -1e300, y1 = -1e300;
  for (int i = 0; i < map.rows; ++i)
    for (const cv::Vec2f* m = map.ptr<cv::Vec2f>(i), *e = m + map.cols; m != e; ++m)
      if (std::isfinite((*m)[0])) x0 = std::min<double>(x0, (*m)[0]), x1 = std::max<double>(x1, (*m)[0]),
                                  y0 = std::min<double>(y0, (*m)[1]), y1 = std::max<double>(y1, (*m)[1]);
  img.box = x0 > x1 ? cv::Rect() : cv::Rect(cv::Point(int(std::floor(x0)) - 1, int(std::floor(y0)) - 1),
                                            cv::Point(int(std::ceil(x1)) + 2, int(std::ceil(y1)) + 2)) &
                                       cv::Rect(cv::Point(0, 0), size);
  if (img.box.empty()) return;
  img.rgba.create(img.box.size(), CV_32FC4);
  img.rgba.setTo(cv::Scalar::all(0));
  img.labels.create(img.box.size(), CV_32SC1);
  img.labels.setTo(cv::Scalar(0));
  cv::Mat best(img.box.size(), CV_32FC1, cv::Scalar(-1.0f));  // alpha of the sample kept per pixel
  const int ne = static_cast<int>(L.exemplars.size());
  // Sub-labels from the heaviest exemplar (the first on a tie) when it has its own.
  int label_source = -1;
  for (int e = 0; e < ne; ++e)
    if (label_source < 0 || L.exemplar_weights[e] > L.exemplar_weights[label_source]) label_source = e;
  // Without its own sub-labels the frame's guide has none (composite_layers), so the target's has none either.
  const bool exemplar_labels = label_source >= 0 && !L.exemplars[label_source]->sublabels.empty();
  // Sample at the grid triangle with corners (ia, ja), (ib, jb), (ic, jc) and weights w.
  // An exemplar's image of the point with weights w in the grid triangle (ci, cj): its own map at the
  // three corners, interpolated alike (so at a frame's own pose, exactly the output pixel). False where
  // its map has no value at a corner.
  auto image_of = [](const ExemplarLayer& ex, const int (&ci)[3], const int (&cj)[3], const Eigen::Vector3d& w,
                     double& yx, double& yy) {
    yx = yy = 0;
    for (int k = 0; k < 3; ++k) {
      const cv::Vec2f m = ex.map.ptr<cv::Vec2f>(ci[k])[cj[k]];
      if (!std::isfinite(m[0])) return false;
      yx += w[k] * m[0], yy += w[k] * m[1];
    }
    return true;
  };
  auto shade = [&](const int (&ci)[3], const int (&cj)[3], const Eigen::Vector3d& w, const Eigen::Vector2d& x) {
    if (ne == 0) return snap_opaque(sample_premultiplied(L.texture, L.texture_origin, x.x(), x.y()));
    cv::Vec4f c(0, 0, 0, 0);
    double yx, yy;
    for (int e = 0; e < ne; ++e)
      if (image_of(*L.exemplars[e], ci, cj, w, yx, yy))
        c += sample_premultiplied(L.exemplars[e]->image, L.exemplars[e]->origin, yx, yy) * float(L.exemplar_weights[e]);
    return snap_opaque(c);
  };
  // Quads that can only show transparent samples are skipped (exact tests, so the output is unchanged):
  // with a texture, a sample inside a grid quad reads exactly its four corner texels; with exemplars, a
  // sample reads the painted layer inside the box of the quad's corner images (+1 px of bilinear taps),
  // which an integral image of the painted pixels answers in four reads.
  std::vector<cv::Mat> local_sums(ne);  // for exemplar layers built by hand, without their painted_sum
  std::vector<const cv::Mat*> painted_sum(ne);
  for (int e = 0; e < ne; ++e) {
    painted_sum[e] = &L.exemplars[e]->painted_sum;
    if (painted_sum[e]->empty()) painted_sum[e] = &(local_sums[e] = painted_pixel_sum(L.exemplars[e]->image));
  }
  auto quad_empty = [&](int i, int j) {
    if (ne == 0) {
      for (int di = 0; di < 2; ++di)
        for (int dj = 0; dj < 2; ++dj)
          if (texel_alpha(L.texture, grid.y + i + di - L.texture_origin.y, grid.x + j + dj - L.texture_origin.x) > 0)
            return false;
      return true;
    }
    for (int e = 0; e < ne; ++e) {
      const ExemplarLayer& ex = *L.exemplars[e];
      float x0 = 1e30f, x1 = -1e30f, y0 = 1e30f, y1 = -1e30f;
      for (int di = 0; di < 2; ++di)
        for (int dj = 0; dj < 2; ++dj) {
          const cv::Vec2f m = ex.map.ptr<cv::Vec2f>(i + di)[j + dj];
          if (!std::isfinite(m[0])) continue;  // this exemplar gives nothing at that corner
          x0 = std::min(x0, m[0]), x1 = std::max(x1, m[0]), y0 = std::min(y0, m[1]), y1 = std::max(y1, m[1]);
        }
      if (x0 > x1) continue;
      // Texels read by bilinear samples at frame positions in [x0, x1] x [y0, y1] (centres at +0.5).
      const cv::Mat& sum = *painted_sum[e];
      const int c0 = std::max(0, int(std::floor(x0 - 0.5f)) - ex.origin.x), c1 = std::min(sum.cols - 1, int(std::floor(x1 - 0.5f)) + 2 - ex.origin.x);
      const int r0 = std::max(0, int(std::floor(y0 - 0.5f)) - ex.origin.y), r1 = std::min(sum.rows - 1, int(std::floor(y1 - 0.5f)) + 2 - ex.origin.y);
      if (c0 >= c1 || r0 >= r1) continue;
      if (sum.at<int>(r1, c1) - sum.at<int>(r0, c1) - sum.at<int>(r1, c0) + sum.at<int>(r0, c0) > 0) return false;
    }
    return true;
  };
  for (int i = 0; i + 1 < map.rows; ++i) {
    const cv::Vec2f* m0 = map.ptr<cv::Vec2f>(i);
    const cv::Vec2f* m1 = map.ptr<cv::Vec2f>(i + 1);
    for (int j = 0; j + 1 < map.cols; ++j) {
      if (quad_empty(i, j)) continue;
      // Two triangles per grid quad: (00, 01, 11) and (00, 11, 10) as (row, col) offsets.
      for (int half = 0; half < 2; ++half) {
        const int ci[3] = {i, half ? i + 1 : i, i + 1};
        const int cj[3] = {j, j + 1, half ? j : j + 1};
        const cv::Vec2f q[3] = {m0[j], half ? m1[j + 1] : m0[j + 1], half ? m1[j] : m1[j + 1]};
        if (!(std::isfinite(q[0][0]) && std::isfinite(q[1][0]) && std::isfinite(q[2][0]))) continue;
        Eigen::Matrix2d e;
        e << q[1][0] - q[0][0], q[2][0] - q[0][0], q[1][1] - q[0][1], q[2][1] - q[0][1];
        const double det = e.determinant();
        if (std::abs(det) < 1e-12) continue;
        const Eigen::Matrix2d inv = e.inverse();
        const int px0 = std::max(img.box.x, int(std::floor(std::min({q[0][0], q[1][0], q[2][0]}) - 0.5f)));
        const int px1 = std::min(img.box.br().x - 1, int(std::ceil(std::max({q[0][0], q[1][0], q[2][0]}) - 0.5f)));
        const int py0 = std::max(img.box.y, int(std::floor(std::min({q[0][1], q[1][1], q[2][1]}) - 0.5f)));
        const int py1 = std::min(img.box.br().y - 1, int(std::ceil(std::max({q[0][1], q[1][1], q[2][1]}) - 0.5f)));
        for (int py = py0; py <= py1; ++py)
          for (int px = px0; px <= px1; ++px) {
            const Eigen::Vector2d b = inv * Eigen::Vector2d(px + 0.5 - q[0][0], py + 0.5 - q[0][1]);
            const Eigen::Vector3d w(1 - b.x() - b.y(), b.x(), b.y());
            // Closed test with a small tolerance: shared edges are covered by both sides, no cracks.
            if (w.minCoeff() < -1e-9) continue;
            const double tx = grid.x + 0.5 + cj[0] * w[0] + cj[1] * w[1] + cj[2] * w[2];
            const double ty = grid.y + 0.5 + ci[0] * w[0] + ci[1] * w[1] + ci[2] * w[2];
            const int r = py - img.box.y, c = px - img.box.x;
            float& kept = best.ptr<float>(r)[c];
            // A covered pixel keeps its first sample unless a later one is more opaque (folds).
            if (kept >= 1.0f) continue;
            const cv::Vec4f col = shade(ci, cj, w, Eigen::Vector2d(tx, ty));
            if (col[3] <= kept) continue;
            kept = col[3];
            img.rgba.ptr<cv::Vec4f>(r)[c] = col;
            int& lab = img.labels.ptr<int>(r)[c];
            lab = 0;
            if (col[3] >= 0.5f) {
              int sub = 0;
              double yx, yy;
              if (exemplar_labels && image_of(*L.exemplars[label_source], ci, cj, w, yx, yy)) {
                const ExemplarLayer& ex = *L.exemplars[label_source];
                const int si = int(std::floor(yy)) - ex.origin.y, sj = int(std::floor(yx)) - ex.origin.x;
                if (si >= 0 && sj >= 0 && si < ex.sublabels.rows && sj < ex.sublabels.cols) sub = ex.sublabels.ptr<uchar>(si)[sj];
              } else if (ne == 0) {
                const int si = int(std::floor(ty)), sj = int(std::floor(tx));
                if (!L.sublabels.empty() && si >= 0 && sj >= 0 && si < L.sublabels.rows && sj < L.sublabels.cols)
                  sub = L.sublabels.ptr<uchar>(si)[sj];
              }
              lab = 1 + 16 * L.layer_index + std::min(sub, 14);  // clamped: not rescanned per frame
            }
          }
      }
    }
  }
}

}  // namespace

cv::Mat composed_map(const MeshVertices& rest, const MeshTriangles& triangles, const MeshVertices& deformed,
                     cv::Rect grid, const cv::Mat& field, cv::Point field_origin) {
  check_mesh(rest, triangles, deformed, "deformed");
  if (grid.width <= 0 || grid.height <= 0) throw bad("grid", "must be a non-empty rectangle");
  if (!field.empty() && field.type() != CV_32FC2) throw bad("field", "must be H x W x 2 float32");
  const TriangleLocator locator(rest, triangles);
  cv::Mat out;
  composed_map_into(locator, triangles, deformed, grid, field, field_origin, out);
  return out;
}

ExemplarLayer exemplar_layer(const PuppetLayer& layer, const cv::Mat& frame_layer, const cv::Mat& frame_sublabels,
                             const MeshVertices& deformed, cv::Rect crop, const cv::Mat& field) {
  check_rgba(frame_layer, "frame_layer");
  if (!frame_sublabels.empty() && (frame_sublabels.channels() != 1 || frame_sublabels.size() != frame_layer.size()))
    throw bad("frame_sublabels", "must be one channel, the size of the frame layer");
  if (!field.empty() && field.size() != crop.size()) throw bad("field", "must have the crop's size");
  ExemplarLayer ex;
  ex.map = composed_map(layer.rest, layer.triangles, deformed, crop, field, crop.tl());
  cv::Mat alpha;
  cv::extractChannel(frame_layer, alpha, 3);
  const cv::Rect painted = cv::boundingRect(alpha > 0);
  const cv::Rect box = painted.empty() ? cv::Rect(0, 0, 1, 1)
                                       : (painted + cv::Size(2, 2) - cv::Point(1, 1)) & cv::Rect(cv::Point(0, 0), frame_layer.size());
  ex.image = frame_layer(box).clone();
  ex.origin = box.tl();
  ex.painted_sum = painted_pixel_sum(ex.image);
  if (!frame_sublabels.empty()) {
    cv::Mat sub;
    frame_sublabels(box).convertTo(sub, CV_32S);
    cv::min(cv::max(sub, 0), 14, sub);
    sub.convertTo(ex.sublabels, CV_8U);
  }
  return ex;
}

void render_layers(const std::vector<LayerDraw>& layers, cv::Size size, RenderResult& out) {
  if (size.width <= 0 || size.height <= 0) throw bad("size", "output size must be positive");
  for (size_t n = 0; n < layers.size(); ++n) {
    const LayerDraw& L = layers[n];
    const std::string name = "layers[" + std::to_string(n) + "]";
    if (!L.rest || !L.triangles) throw bad(name, "has no mesh");
    check_mesh(*L.rest, *L.triangles, L.posed, name);
    if (L.exemplars.empty()) check_rgba(L.texture, name + ".texture");
    if (!L.residual.empty() && L.residual.type() != CV_32FC2) throw bad(name + ".residual", "must be H x W x 2 float32");
    if (!L.sublabels.empty() && L.sublabels.type() != CV_8UC1) throw bad(name + ".sublabels", "must be uint8");
    if (L.layer_index < 0 || L.layer_index > 31) throw bad(name, "layer_index must be in 0..31 (label palette)");
    if (L.exemplar_weights.size() != L.exemplars.size()) throw bad(name, "needs one weight per exemplar");
    const cv::Size g = L.grid.empty() ? cv::Size() : L.grid.size();
    for (size_t e = 0; e < L.exemplars.size(); ++e) {
      const ExemplarLayer* ex = L.exemplars[e];
      if (!ex) throw bad(name, "null exemplar");
      check_rgba(ex->image, name + ".exemplars[" + std::to_string(e) + "].image");
      if (!ex->sublabels.empty() && (ex->sublabels.type() != CV_8UC1 || ex->sublabels.size() != ex->image.size()))
        throw bad(name + ".exemplars[" + std::to_string(e) + "].sublabels", "must be uint8 the size of the image");
      if (L.grid.empty() || ex->map.type() != CV_32FC2 || ex->map.size() != g)
        throw bad(name + ".exemplars[" + std::to_string(e) + "].map", "must be H x W x 2 float32 over the layer's grid");
    }
  }
  // create() keeps the caller's buffers when the size matches: no fresh pages to fault in per frame.
  out.rgba.create(size, CV_32FC4);
  out.rgba.setTo(cv::Scalar::all(0));  // premultiplied while compositing
  out.labels.create(size, CV_32SC1);
  out.labels.setTo(cv::Scalar(0));

  // Every layer into its own buffer (layers in parallel; a layer alone is serial, so deterministic),
  // then composited back to front.
  std::vector<LayerImage> drawn(layers.size());
#pragma omp parallel for schedule(dynamic)
  for (int n = 0; n < int(layers.size()); ++n) draw_layer(layers[n], size, drawn[n]);
#pragma omp parallel for schedule(static)
  for (int py = 0; py < size.height; ++py) {
    cv::Vec4f* dst = out.rgba.ptr<cv::Vec4f>(py);
    int* lab = out.labels.ptr<int>(py);
    for (const LayerImage& img : drawn) {
      if (py < img.box.y || py >= img.box.br().y) continue;
      const cv::Vec4f* src = img.rgba.ptr<cv::Vec4f>(py - img.box.y);
      const int* sl = img.labels.ptr<int>(py - img.box.y);
      for (int c = 0; c < img.box.width; ++c) {
        cv::Vec4f& d = dst[img.box.x + c];
        d = src[c] + d * (1 - src[c][3]);
        if (sl[c]) lab[img.box.x + c] = sl[c];
      }
    }
    for (int c = 0; c < size.width; ++c) {  // back to straight alpha (clamped: rounding can pass 1)
      cv::Vec4f& p = dst[c];
      p = p[3] > 0 ? cv::Vec4f(std::min(p[0] / p[3], 1.0f), std::min(p[1] / p[3], 1.0f), std::min(p[2] / p[3], 1.0f),
                               std::min(p[3], 1.0f))
                   : cv::Vec4f(0, 0, 0, 0);
    }
  }
}

RenderResult render_layers(const std::vector<LayerDraw>& layers, cv::Size size) {
  RenderResult out;
  render_layers(layers, size, out);
  return out;
}

void segmentation_guide(const cv::Mat& labels, cv::Mat& out) {
  if (labels.type() != CV_32SC1) throw bad("labels", "must be an H x W int32 label image");
  // Octal digits of n spread over the channels: bits (0,3,6) -> R, (1,4,7) -> G, (2,5,8) -> B.
  cv::Vec3b palette[512];
  palette[0] = cv::Vec3b(0, 0, 0);
  for (int n = 1; n < 512; ++n)
    for (int ch = 0; ch < 3; ++ch) {
      const int digit = ((n >> ch) & 1) | (((n >> (ch + 3)) & 1) << 1) | (((n >> (ch + 6)) & 1) << 2);
      palette[n][ch] = static_cast<uchar>(31 + 32 * digit);
    }
  out.create(labels.size(), CV_8UC3);
  int bad_rows = 0;
#pragma omp parallel for schedule(static) reduction(+ : bad_rows)
  for (int i = 0; i < labels.rows; ++i) {
    const int* l = labels.ptr<int>(i);
    cv::Vec3b* o = out.ptr<cv::Vec3b>(i);
    bool ok = true;
    for (int j = 0; j < labels.cols; ++j) {
      const unsigned n = static_cast<unsigned>(l[j]);
      ok &= n < 512;
      o[j] = palette[n < 512 ? n : 0];
    }
    bad_rows += !ok;
  }
  if (bad_rows) throw bad("labels", "values must lie in 0..511 (see label_id)");
}

cv::Mat segmentation_guide(const cv::Mat& labels) {
  cv::Mat out;
  segmentation_guide(labels, out);
  return out;
}

cv::Mat appearance_guide(const cv::Mat& rgba, const cv::Mat& labels, double sigma_space) {
  cv::Mat out;
  appearance_guide(rgba, labels, sigma_space, out);
  return out;
}

void appearance_guide(const cv::Mat& rgba, const cv::Mat& labels, double sigma_space, cv::Mat& out) {
  if (rgba.type() != CV_32FC4) throw bad("rgba", "must be H x W x 4 float32 (straight alpha)");
  if (labels.type() != CV_32SC1 || labels.size() != rgba.size())
    throw bad("labels", "must be an int32 label image the size of rgba");
  if (!std::isfinite(sigma_space)) throw bad("sigma_space", "must be finite");
  if (out.data == rgba.data) throw bad("out", "must not be the input image");
  out.create(rgba.size(), CV_32FC4);
  out.setTo(cv::Scalar::all(0));
  // Bounding box of every label.
  std::map<int, cv::Rect> boxes;
  for (int i = 0; i < labels.rows; ++i) {
    const int* l = labels.ptr<int>(i);
    for (int j = 0; j < labels.cols; ++j) {
      if (l[j] == 0) continue;
      auto it = boxes.find(l[j]);
      if (it == boxes.end()) boxes.emplace(l[j], cv::Rect(j, i, 1, 1));
      else it->second |= cv::Rect(j, i, 1, 1);
    }
  }
  if (sigma_space <= 0) {
    rgba.copyTo(out, labels != 0);
    return;
  }
  const int radius = static_cast<int>(std::ceil(3 * sigma_space));
  const cv::Mat kernel = cv::getGaussianKernel(2 * radius + 1, sigma_space, CV_32F);
  const cv::Rect frame(cv::Point(0, 0), rgba.size());
  std::vector<std::pair<int, cv::Rect>> todo(boxes.begin(), boxes.end());
#pragma omp parallel for schedule(dynamic)
  for (int n = 0; n < int(todo.size()); ++n) {
    const int label = todo[n].first;
    const cv::Rect crop = (todo[n].second + cv::Size(2 * radius, 2 * radius) - cv::Point(radius, radius)) & frame;
    // Normalised convolution restricted to this label: blur(mask * premultiplied) / blur(mask).
    cv::Mat masked(crop.size(), CV_32FC4), mask(crop.size(), CV_32FC1);
    for (int i = 0; i < crop.height; ++i) {
      const int* l = labels.ptr<int>(crop.y + i) + crop.x;
      const cv::Vec4f* p = rgba.ptr<cv::Vec4f>(crop.y + i) + crop.x;
      cv::Vec4f* m4 = masked.ptr<cv::Vec4f>(i);
      float* m1 = mask.ptr<float>(i);
      for (int j = 0; j < crop.width; ++j) {
        const bool in = l[j] == label;
        m1[j] = in ? 1.0f : 0.0f;
        m4[j] = in ? cv::Vec4f(p[j][0] * p[j][3], p[j][1] * p[j][3], p[j][2] * p[j][3], p[j][3]) : cv::Vec4f(0, 0, 0, 0);
      }
    }
    cv::Mat blurred, weight;
    cv::sepFilter2D(masked, blurred, CV_32F, kernel, kernel, cv::Point(-1, -1), 0, cv::BORDER_CONSTANT);
    cv::sepFilter2D(mask, weight, CV_32F, kernel, kernel, cv::Point(-1, -1), 0, cv::BORDER_CONSTANT);
    for (int i = 0; i < crop.height; ++i) {
      const int* l = labels.ptr<int>(crop.y + i) + crop.x;
      const cv::Vec4f* b = blurred.ptr<cv::Vec4f>(i);
      const float* w = weight.ptr<float>(i);
      cv::Vec4f* o = out.ptr<cv::Vec4f>(crop.y + i) + crop.x;
      for (int j = 0; j < crop.width; ++j) {
        if (l[j] != label || w[j] <= 0) continue;
        const float a = b[j][3] / w[j];
        o[j] = a > 0 ? cv::Vec4f(b[j][0] / b[j][3], b[j][1] / b[j][3], b[j][2] / b[j][3], a) : cv::Vec4f(0, 0, 0, 0);
      }
    }
  }
}

RenderResult composite_layers(const std::vector<cv::Mat>& layers, const std::vector<cv::Mat>& sublabels) {
  if (layers.empty()) throw bad("layers", "no layers to composite");
  if (!sublabels.empty() && sublabels.size() != layers.size())
    throw bad("sublabels", "needs one entry (possibly empty) per layer");
  if (layers.size() > 32) throw bad("layers", "at most 32 layers (label palette)");
  for (size_t l = 0; l < layers.size(); ++l) {
    check_rgba(layers[l], layer_name(int(l)));
    if (layers[l].size() != layers[0].size()) throw bad(layer_name(int(l)), "size differs from layers[0]");
    if (!sublabels.empty() && !sublabels[l].empty()) {
      if (sublabels[l].type() != CV_8UC1 || sublabels[l].size() != layers[0].size())
        throw bad("sublabels[" + std::to_string(l) + "]", "must be uint8 H x W, the size of the layers");
      check_sublabel_range(sublabels[l], "sublabels[" + std::to_string(l) + "]");
    }
  }
  RenderResult out;
  out.rgba = cv::Mat(layers[0].size(), CV_32FC4, cv::Scalar::all(0));
  out.labels = cv::Mat(layers[0].size(), CV_32SC1, cv::Scalar(0));
  for (size_t l = 0; l < layers.size(); ++l) {
#pragma omp parallel for schedule(static)
    for (int i = 0; i < out.rgba.rows; ++i) {
      cv::Vec4f* dst = out.rgba.ptr<cv::Vec4f>(i);
      int* lab = out.labels.ptr<int>(i);
      for (int j = 0; j < out.rgba.cols; ++j) {
        const cv::Vec4f src = premultiplied_texel(layers[l], i, j);
        dst[j] = src + dst[j] * (1 - src[3]);
        if (src[3] >= 0.5f) {
          const int sub = (sublabels.empty() || sublabels[l].empty()) ? 0 : sublabels[l].ptr<uchar>(i)[j];
          lab[j] = 1 + 16 * int(l) + sub;
        }
      }
    }
  }
  out.rgba.forEach<cv::Vec4f>([](cv::Vec4f& p, const int*) {
    p = p[3] > 0 ? cv::Vec4f(p[0] / p[3], p[1] / p[3], p[2] / p[3], p[3]) : cv::Vec4f(0, 0, 0, 0);
  });
  return out;
}

TargetGuides target_guides(const PuppetPoser& poser, const VotedFrames& vote, const MeshVertices& target_joints,
                           const GuideOptions& options, const Progress& progress) {
  TargetGuides out;
  target_guides(poser, vote, target_joints, options, out, progress);
  return out;
}

void target_guides(const PuppetPoser& poser, const VotedFrames& vote, const MeshVertices& target_joints,
                   const GuideOptions& options, TargetGuides& out, const Progress& progress) {
  const int nl = poser.num_layers();
  const int ne = static_cast<int>(vote.weights.size());
  if (ne == 0) throw bad("vote", "empty vote (no source frames for this target frame)");
  check_blend_weights(vote.weights, "vote.weights");
  if (!vote.layer_weights.empty()) {
    if (int(vote.layer_weights.size()) != nl)
      throw bad("vote.layer_weights", "has " + std::to_string(vote.layer_weights.size()) + " layers, the puppet has " +
                                          std::to_string(nl));
    for (int l = 0; l < nl; ++l) {
      if (int(vote.layer_weights[l].size()) != ne)
        throw bad("vote.layer_weights", "needs one weight per voted frame (" + std::to_string(ne) + ") for each layer");
      check_blend_weights(vote.layer_weights[l], "vote.layer_weights");
    }
  }
  auto weights_of = [&](int l) -> const std::vector<double>& {
    return vote.layer_weights.empty() ? vote.weights : vote.layer_weights[l];
  };
  if (options.size.width <= 0 || options.size.height <= 0) throw bad("size", "output size must be positive");
  const bool blend_shape = options.mode != BlendMode::SkeletonOnly;
  const bool blend_residual = options.mode == BlendMode::ArapBlendResidual || options.mode == BlendMode::Full;
  const bool blend_texture = options.mode == BlendMode::Full;
  auto check_per_layer = [&](size_t n, const char* name) {
    if (int(n) != nl) throw bad(name, "has " + std::to_string(n) + " layers, the puppet has " + std::to_string(nl));
  };
  if (blend_shape) {
    check_per_layer(vote.meshes.size(), "vote.meshes");
    if (int(vote.source_joints.size()) != ne)
      throw bad("vote.source_joints", "needs one skeleton per voted frame (" + std::to_string(ne) + ")");
  }
  if (blend_residual) check_per_layer(vote.residuals.size(), "vote.residuals");
  const bool sampled = blend_texture && !vote.exemplars.empty();  // P_t sampled from the painted layers
  if (sampled) check_per_layer(vote.exemplars.size(), "vote.exemplars");
  else if (blend_texture) check_per_layer(vote.textures.size(), "vote.textures");
  const bool cropped = !vote.crops.empty();
  if (cropped) check_per_layer(vote.crops.size(), "vote.crops");
  std::vector<int> order = options.draw_order;
  if (order.empty())
    for (int l = 0; l < nl; ++l) order.push_back(l);
  if (int(order.size()) != nl) throw bad("draw_order", "must list every layer once");
  {
    std::vector<char> seen(nl, 0);
    for (int l : order) {
      if (l < 0 || l >= nl || seen[l]) throw bad("draw_order", "must list every layer once");
      seen[l] = 1;
    }
  }

  std::vector<MeshVertices> local(nl);
  out.textures.resize(nl);
  out.residuals.resize(nl);
  out.rois.resize(nl);
  std::vector<std::vector<Similarity2>> layer_to_local(nl);
  for (int l = 0; l < nl; ++l) {
    const cv::Size expected = cropped ? vote.crops[l].size() : poser.layer(l).texture.size();
    if (sampled) {
      if (int(vote.exemplars[l].size()) != ne)
        throw bad("vote.exemplars[" + std::to_string(l) + "]", "needs one painted layer per voted frame (" + std::to_string(ne) + ")");
      for (const ExemplarLayer& ex : vote.exemplars[l]) {
        check_rgba(ex.image, "vote.exemplars[" + std::to_string(l) + "].image");
        if (ex.map.type() != CV_32FC2 || ex.map.size() != expected)
          throw bad("vote.exemplars[" + std::to_string(l) + "].map",
                    cropped ? "maps must be float32 (H, W, 2) of the layer crop's size" : "maps must be float32 (H, W, 2) of the template's size");
      }
    } else if (blend_texture)
      for (const cv::Mat& t : vote.textures[l])
        if (t.size() != expected)
          throw bad("vote.textures[" + std::to_string(l) + "]",
                    cropped ? "textures must have the layer crop's size" : "textures must have the template texture's size");
    if (blend_residual)
      for (const cv::Mat& r : vote.residuals[l])
        if (cropped && r.size() != expected)
          throw bad("vote.residuals[" + std::to_string(l) + "]", "residual fields must have the layer crop's size");
    if (!blend_shape) continue;
    if (int(vote.meshes[l].size()) != ne)
      throw bad("vote.meshes[" + std::to_string(l) + "]", "needs one mesh per voted frame (" + std::to_string(ne) + ")");
    for (int k = 0; k < ne; ++k) layer_to_local[l].push_back(poser.to_local(l, vote.source_joints[k]));
  }
  progress.throw_if_cancelled();
  std::string error;
#pragma omp parallel for schedule(dynamic)
  for (int l = 0; l < nl; ++l) {
    try {
      const PuppetLayer& layer = poser.layer(l);
      local[l] = blend_shape ? poser.solver(l).blend(vote.meshes[l], weights_of(l), layer_to_local[l]) : layer.rest;
      // Cropped inputs are blended whole: the crop is then the blended images' template rectangle.
      out.rois[l] = cropped ? vote.crops[l] : mesh_roi(layer.rest, layer.texture.size(), 2);
      const cv::Rect blend_roi = cropped ? cv::Rect() : out.rois[l];
      if (blend_residual) blend_fields(vote.residuals[l], weights_of(l), blend_roi, out.residuals[l]);
      else out.residuals[l].release();
      if (blend_texture && !sampled) blend_textures(vote.textures[l], weights_of(l), blend_roi, out.textures[l]);
      else out.textures[l].release();
    } catch (const std::exception& e) {
#pragma omp critical
      if (error.empty()) error = "layer " + std::to_string(l) + ": " + e.what();
    }
  }
  if (!error.empty()) throw std::invalid_argument(error);
  progress.report(0.4);
  progress.throw_if_cancelled();

  if (blend_shape) {
    const PoseOffsets offsets = poser.blend_offsets(vote.meshes, vote.source_joints, vote.weights);
    out.posed = poser.pose(local, target_joints, &offsets);
  } else {
    out.posed = poser.pose(local, target_joints);
  }
  progress.report(0.5);
  progress.throw_if_cancelled();

  std::vector<LayerDraw> draws;
  for (int l : order) {
    LayerDraw d;
    d.rest = &poser.layer(l).rest;
    d.triangles = &poser.layer(l).triangles;
    d.posed = out.posed[l];
    d.texture = blend_texture && !sampled ? out.textures[l] : poser.layer(l).texture;
    d.texture_origin = blend_texture && !sampled ? out.rois[l].tl() : cv::Point(0, 0);
    d.grid = out.rois[l];
    if (sampled)
      for (int k = 0; k < ne; ++k) {
        d.exemplars.push_back(&vote.exemplars[l][k]);
        d.exemplar_weights.push_back(weights_of(l)[k]);
      }
    d.residual = out.residuals[l];
    d.residual_origin = out.rois[l].tl();
    d.sublabels = poser.layer(l).sublabels;
    d.layer_index = l;
    draws.push_back(std::move(d));
  }
  render_layers(draws, options.size, out.render);
  progress.report(0.7);
  progress.throw_if_cancelled();
  segmentation_guide(out.render.labels, out.seg);
  appearance_guide(out.render.rgba, out.render.labels, options.sigma_space, out.app);
  progress.report(1.0);
}

}  // namespace toonsynth
