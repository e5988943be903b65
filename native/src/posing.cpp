#include "toonsynth/posing.hpp"

#include <Eigen/Dense>
#include <Eigen/Geometry>
#include <cmath>
#include <stdexcept>
#include <string>

#include "layer_checks.hpp"

namespace toonsynth {
using namespace layer_checks;
namespace {

bool finite_row(const Points& m, int r) { return r >= 0 && r < m.rows() && m.row(r).allFinite(); }

// The prepared puppet's layers as the poser keeps them: lattice meshes, attachments, the template
// image (shared, not copied) and the sub-labels as the label palette's 0..14.
std::vector<PuppetLayer> posable_layers(const PreparedPuppet& prepared) {
  const std::vector<Layer>& layers = prepared.puppet.layers;
  if (prepared.meshes.size() != layers.size()) throw bad("prepared", "needs one lattice mesh per layer");
  std::vector<PuppetLayer> out;
  for (size_t l = 0; l < layers.size(); ++l) {
    PuppetLayer p{prepared.meshes[l].rest, prepared.meshes[l].triangles, layers[l].attachments, layers[l].rgba, cv::Mat()};
    if (!layers[l].labels.empty()) {
      double lo, hi;
      cv::minMaxLoc(layers[l].labels, &lo, &hi);
      if (hi > 14)
        throw bad("layer '" + layers[l].name + "'", "at most 14 sub-labels are supported, got " + std::to_string(int(hi)));
      if (lo < 0) throw bad("layer '" + layers[l].name + "'", "sub-label " + std::to_string(int(lo)) + " is negative");
      layers[l].labels.convertTo(p.sublabels, CV_8U);
    }
    out.push_back(std::move(p));
  }
  return out;
}

}  // namespace

Similarity2 layer_frame(const std::vector<Attachment>& attachments, const Points& template_joints,
                        const Points& joints, const std::vector<int>& parents, bool allow_scale) {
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
  Points f(from.size(), 2), t(to.size(), 2);
  for (size_t i = 0; i < from.size(); ++i) {
    f.row(i) = from[i].transpose();
    t.row(i) = to[i].transpose();
  }
  return fit_similarity(f, t, allow_scale);
}

PuppetPoser::PuppetPoser(const PreparedPuppet& prepared, std::vector<int> parents, PoseOptions options)
    : PuppetPoser(posable_layers(prepared), prepared.puppet.junctions, template_joints(prepared.puppet), std::move(parents),
                  options) {}

PuppetPoser::PuppetPoser(std::vector<PuppetLayer> layers, std::vector<Junction> junctions,
                         Points template_joints, std::vector<int> parents, PoseOptions options)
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
    const Junction& jn = junctions_[j];
    if (jn.layer_a < 0 || jn.layer_a >= nl || jn.layer_b < 0 || jn.layer_b >= nl || jn.layer_a == jn.layer_b)
      throw bad("junctions[" + std::to_string(j) + "]", "must join two different existing layers");
    auto [ta, wa] = layers_data_[jn.layer_a].solver.locate(jn.point_a);
    auto [tb, wb] = layers_data_[jn.layer_b].solver.locate(jn.point_b);
    junction_constraints_.push_back({{ta, wa}, {tb, wb}});
  }
  // Pose system per layer: L + soft constraint rows (+ a tiny proximal term for unconstrained parts).
  for (int l = 0; l < nl; ++l) {
    LayerData& d = layers_data_[l];
    const Triangles& tri = layers_[l].triangles;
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

Similarity2 PuppetPoser::to_local(int l, const Points& joints) const {
  return layer_frame(layers_[l].attachments, template_joints_, joints, parents_, options_.allow_scale).inverse();
}

Eigen::Vector2d PuppetPoser::point_on(int l, const Constraint& c, const Points& v) const {
  const Triangles& tri = layers_[l].triangles;
  Eigen::Vector2d p = Eigen::Vector2d::Zero();
  for (int k = 0; k < 3; ++k) p += c.weights[k] * v.row(tri(c.triangle, k)).transpose();
  return p;
}

PoseOffsets PuppetPoser::blend_offsets(const std::vector<std::vector<Points>>& meshes,
                                       const std::vector<Points>& source_joints,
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

std::vector<Points> PuppetPoser::pose(const std::vector<Points>& local,
                                            const Points& target_joints, const PoseOffsets* offsets) const {
  const int nl = num_layers();
  if (int(local.size()) != nl)
    throw bad("local", "has " + std::to_string(local.size()) + " meshes for " + std::to_string(nl) + " layers");
  for (int l = 0; l < nl; ++l)
    if (local[l].rows() != layers_[l].rest.rows() || !local[l].allFinite())
      throw bad("local[" + std::to_string(l) + "]", "must be a finite mesh with the layer's " +
                                                        std::to_string(layers_[l].rest.rows()) + " vertices");
  if (offsets && (int(offsets->attachments.size()) != nl || offsets->junctions.size() != junctions_.size()))
    throw bad("offsets", "need one entry per layer attachment and per junction");
  std::vector<Points> v(nl);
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
      const Triangles& tri = layers_[l].triangles;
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
      v[l] = Points(Eigen::MatrixXd(d.factor->solve(rhs)));
    }
  }
  return v;
}
}  // namespace toonsynth
