#include "toonsynth/blend.hpp"

#include <Eigen/Dense>
#include <cmath>
#include <limits>
#include <map>
#include <numeric>
#include <queue>
#include <stdexcept>
#include <string>

namespace toonsynth {
namespace {

constexpr double kTwoPi = 6.283185307179586476925286766559;

Eigen::Matrix2d rotation(double angle) {
  Eigen::Matrix2d r;
  r << std::cos(angle), -std::sin(angle), std::sin(angle), std::cos(angle);
  return r;
}

std::invalid_argument bad(const std::string& name, const std::string& what) {
  return std::invalid_argument(name + ": " + what);
}

// Angle of the rotation R in the polar split A = R S (2D closed form).
double polar_angle(const Eigen::Matrix2d& a) { return std::atan2(a(1, 0) - a(0, 1), a(0, 0) + a(1, 1)); }

}  // namespace

Eigen::Vector2d Similarity2::apply(const Eigen::Vector2d& p) const {
  return scale * (rotation(angle) * p) + translation;
}

Points Similarity2::apply(const Points& v) const {
  const Eigen::Matrix2d m = scale * rotation(angle);
  Points out(v.rows(), 2);
  for (Eigen::Index i = 0; i < v.rows(); ++i) out.row(i) = (m * v.row(i).transpose() + translation).transpose();
  return out;
}

Similarity2 Similarity2::inverse() const {
  Similarity2 inv;
  inv.scale = 1.0 / scale;
  inv.angle = -angle;
  inv.translation = -(inv.scale * (rotation(-angle) * translation));
  return inv;
}

Similarity2 fit_similarity(const Points& from, const Points& to, bool allow_scale) {
  if (from.rows() != to.rows()) throw bad("fit_similarity", "point counts differ");
  std::vector<int> rows;
  for (Eigen::Index i = 0; i < from.rows(); ++i)
    if (from.row(i).allFinite() && to.row(i).allFinite()) rows.push_back(static_cast<int>(i));
  if (rows.empty()) throw bad("fit_similarity", "no finite point pairs to fit a frame to");
  Eigen::Vector2d cf = Eigen::Vector2d::Zero(), ct = Eigen::Vector2d::Zero();
  for (int i : rows) {
    cf += from.row(i).transpose();
    ct += to.row(i).transpose();
  }
  cf /= rows.size();
  ct /= rows.size();
  // 2D Procrustes: the best angle is atan2 of the summed cross and dot products.
  double dot = 0, cross = 0, norm_from = 0;
  for (int i : rows) {
    const Eigen::Vector2d p = from.row(i).transpose() - cf, q = to.row(i).transpose() - ct;
    dot += p.dot(q);
    cross += p.x() * q.y() - p.y() * q.x();
    norm_from += p.squaredNorm();
  }
  Similarity2 s;
  s.angle = (dot == 0 && cross == 0) ? 0.0 : std::atan2(cross, dot);
  s.scale = (allow_scale && norm_from > 1e-12) ? std::hypot(dot, cross) / norm_from : 1.0;
  s.translation = ct - s.scale * (rotation(s.angle) * cf);
  return s;
}

void check_blend_weights(const std::vector<double>& weights, const char* name) {
  if (weights.empty()) throw bad(name, "empty vote (no source frames to blend)");
  double sum = 0;
  for (size_t k = 0; k < weights.size(); ++k) {
    if (!std::isfinite(weights[k]) || weights[k] < 0)
      throw bad(name, "weight " + std::to_string(k) + " is " + std::to_string(weights[k]) +
                          ", weights must be finite and >= 0");
    sum += weights[k];
  }
  if (std::abs(sum - 1.0) > 1e-6)
    throw bad(name, "weights sum to " + std::to_string(sum) + ", they must sum to 1 (normalise the vote)");
}

BlendSolver::BlendSolver(const Points& rest, const Triangles& triangles)
    : rest_(rest), triangles_(triangles) {
  const int nv = static_cast<int>(rest.rows()), nt = static_cast<int>(triangles.rows());
  if (nv == 0 || nt == 0) throw bad("mesh", "empty mesh (no vertices or no triangles)");
  if (!rest.allFinite()) throw bad("rest", "vertices contain NaN or infinity");
  inverse_edges_.resize(nt);
  areas_.resize(nt);
  std::vector<Eigen::Triplet<double>> g;  // 2T x V gradient operator, rows scaled by sqrt(area)
  g.reserve(6 * nt);
  for (int t = 0; t < nt; ++t) {
    for (int c = 0; c < 3; ++c)
      if (triangles(t, c) < 0 || triangles(t, c) >= nv)
        throw bad("triangles", "triangle " + std::to_string(t) + " indexes vertex " +
                                   std::to_string(triangles(t, c)) + ", the mesh has " + std::to_string(nv));
    Eigen::Matrix2d e;
    e.col(0) = (rest.row(triangles(t, 1)) - rest.row(triangles(t, 0))).transpose();
    e.col(1) = (rest.row(triangles(t, 2)) - rest.row(triangles(t, 0))).transpose();
    const double det = e.determinant();
    if (std::abs(det) < 1e-12) throw bad("triangles", "triangle " + std::to_string(t) + " has zero area");
    inverse_edges_[t] = e.inverse();
    areas_[t] = 0.5 * std::abs(det);
    // grad f = (f1 - f0, f2 - f0) E^-1, i.e. D = [-1 -1; 1 0; 0 1] E^-1 (3 x 2).
    Eigen::Matrix<double, 3, 2> b;
    b << -1, -1, 1, 0, 0, 1;
    const Eigen::Matrix<double, 3, 2> d = b * inverse_edges_[t];
    const double sw = std::sqrt(areas_[t]);
    for (int k = 0; k < 3; ++k)
      for (int c = 0; c < 2; ++c) g.emplace_back(2 * t + c, triangles(t, k), sw * d(k, c));
  }
  Eigen::SparseMatrix<double> grad(2 * nt, nv);
  grad.setFromTriplets(g.begin(), g.end());
  divergence_ = grad.transpose();
  laplacian_ = divergence_ * grad;  // = the cotangent Laplacian of linear finite elements
  regularisation_ = 1e-9 * laplacian_.diagonal().sum() / nv;
  Eigen::SparseMatrix<double> system = laplacian_;
  for (int v = 0; v < nv; ++v) system.coeffRef(v, v) += regularisation_;
  auto factor = std::make_shared<Eigen::SimplicialLLT<Eigen::SparseMatrix<double>>>(system);
  factor_ = factor;
  if (factor->info() != Eigen::Success) throw std::runtime_error("BlendSolver: Laplacian factorisation failed");

  // Triangle adjacency across shared edges, for the angle walk.
  triangle_neighbours_.assign(nt, {});
  std::map<std::pair<int, int>, int> edge_owner;
  for (int t = 0; t < nt; ++t)
    for (int c = 0; c < 3; ++c) {
      int a = triangles(t, c), b = triangles(t, (c + 1) % 3);
      auto key = std::minmax(a, b);
      auto [it, inserted] = edge_owner.emplace(key, t);
      if (!inserted) {
        triangle_neighbours_[t].push_back(it->second);
        triangle_neighbours_[it->second].push_back(t);
      }
    }
  // Components: union-find over vertices joined by triangles.
  std::vector<int> parent(nv);
  std::iota(parent.begin(), parent.end(), 0);
  auto find = [&](int x) {
    while (parent[x] != x) x = parent[x] = parent[parent[x]];
    return x;
  };
  for (int t = 0; t < nt; ++t)
    for (int c = 1; c < 3; ++c) parent[find(triangles(t, c))] = find(triangles(t, 0));
  vertex_component_.assign(nv, -1);
  std::vector<int> id_of_root(nv, -1);
  for (int v = 0; v < nv; ++v) {
    int r = find(v);
    if (id_of_root[r] < 0) id_of_root[r] = num_components_++;
    vertex_component_[v] = id_of_root[r];
  }
  triangle_component_.resize(nt);
  for (int t = 0; t < nt; ++t) triangle_component_[t] = vertex_component_[triangles(t, 0)];
}

std::vector<Eigen::Matrix2d> BlendSolver::gradients(const Points& deformed) const {
  std::vector<Eigen::Matrix2d> out(triangles_.rows());
  for (Eigen::Index t = 0; t < triangles_.rows(); ++t) {
    Eigen::Matrix2d e;
    e.col(0) = (deformed.row(triangles_(t, 1)) - deformed.row(triangles_(t, 0))).transpose();
    e.col(1) = (deformed.row(triangles_(t, 2)) - deformed.row(triangles_(t, 0))).transpose();
    out[t] = e * inverse_edges_[t];
  }
  return out;
}

std::vector<TriangleRotationStretch> BlendSolver::rotation_stretch(const Points& deformed) const {
  const std::vector<Eigen::Matrix2d> a = gradients(deformed);
  const int nt = num_triangles();
  std::vector<TriangleRotationStretch> out(nt);
  for (int t = 0; t < nt; ++t) out[t].angle = polar_angle(a[t]);
  // Walk the adjacency from one seed per component, moving each neighbour's angle by 2*pi multiples
  // to within pi of the triangle it was reached from: a rotating limb gets no 2*pi seams.
  std::vector<char> seen(nt, 0);
  for (int seed = 0; seed < nt; ++seed) {
    if (seen[seed]) continue;
    std::queue<int> todo;
    todo.push(seed);
    seen[seed] = 1;
    while (!todo.empty()) {
      int t = todo.front();
      todo.pop();
      for (int n : triangle_neighbours_[t]) {
        if (seen[n]) continue;
        out[n].angle += kTwoPi * std::round((out[t].angle - out[n].angle) / kTwoPi);
        seen[n] = 1;
        todo.push(n);
      }
    }
  }
  for (int t = 0; t < nt; ++t) out[t].stretch = rotation(-out[t].angle) * a[t];
  return out;
}

Eigen::MatrixXd BlendSolver::gradient_rhs(const std::vector<Eigen::Matrix2d>& target) const {
  const int nt = num_triangles();
  Eigen::MatrixXd rows(2 * nt, 2);  // row 2t+c, column r: sqrt(area) * target_t(r, c)
  for (int t = 0; t < nt; ++t) {
    const double sw = std::sqrt(areas_[t]);
    for (int c = 0; c < 2; ++c)
      for (int r = 0; r < 2; ++r) rows(2 * t + c, r) = sw * target[t](r, c);
  }
  return divergence_ * rows;
}

Points BlendSolver::solve(const std::vector<Eigen::Matrix2d>& target, const Points& guess) const {
  Eigen::MatrixXd rhs = gradient_rhs(target) + regularisation_ * Eigen::MatrixXd(guess);
  Eigen::MatrixXd x = factor_->solve(rhs);
  return Points(x);
}

std::pair<int, Eigen::Vector3d> BlendSolver::locate(const Eigen::Vector2d& p) const {
  int best = 0;
  double best_outside = std::numeric_limits<double>::infinity();
  Eigen::Vector3d best_w;
  for (int t = 0; t < num_triangles(); ++t) {
    const Eigen::Vector2d l = inverse_edges_[t] * (p - rest_.row(triangles_(t, 0)).transpose());
    const Eigen::Vector3d w(1 - l.x() - l.y(), l.x(), l.y());
    const double outside = -std::min(0.0, w.minCoeff());  // 0 inside, grows with the distance
    if (outside < best_outside) {
      best_outside = outside;
      best = t;
      best_w = w;
      if (outside == 0) break;
    }
  }
  return {best, best_w};
}

Points BlendSolver::blend(const std::vector<Points>& examples, const std::vector<double>& weights,
                                const std::vector<Similarity2>& to_local,
                                const std::vector<Triangles>& example_triangles) const {
  if (examples.empty()) throw bad("examples", "empty vote (no source frames to blend)");
  if (weights.size() != examples.size())
    throw bad("weights", "has " + std::to_string(weights.size()) + " entries for " +
                             std::to_string(examples.size()) + " examples");
  check_blend_weights(weights);
  if (!to_local.empty() && to_local.size() != examples.size())
    throw bad("to_local", "has " + std::to_string(to_local.size()) + " transforms for " +
                              std::to_string(examples.size()) + " examples");
  if (!example_triangles.empty() && example_triangles.size() != examples.size())
    throw bad("example_triangles", "has " + std::to_string(example_triangles.size()) + " entries for " +
                                       std::to_string(examples.size()) + " examples");
  const int nv = num_vertices(), nt = num_triangles(), ne = static_cast<int>(examples.size());
  for (int k = 0; k < ne; ++k) {
    const std::string name = "examples[" + std::to_string(k) + "]";
    if (examples[k].rows() != nv)
      throw bad(name, "has " + std::to_string(examples[k].rows()) + " vertices, the rest mesh has " +
                          std::to_string(nv) + " (different topology)");
    if (!examples[k].allFinite()) throw bad(name, "vertices contain NaN or infinity");
    if (!example_triangles.empty() && (example_triangles[k].rows() != triangles_.rows() ||
                                       example_triangles[k] != triangles_))
      throw bad("example_triangles[" + std::to_string(k) + "]", "differs from the rest triangles (different topology)");
  }
  std::vector<Points> local(ne);
  for (int k = 0; k < ne; ++k) local[k] = to_local.empty() ? examples[k] : to_local[k].apply(examples[k]);

  std::vector<std::vector<TriangleRotationStretch>> split(ne);
  for (int k = 0; k < ne; ++k) split[k] = rotation_stretch(local[k]);

  // Across examples: shift each example's angles per component by the 2*pi multiple that brings
  // them nearest to the reference example (the one with the largest weight).
  const int ref = static_cast<int>(std::max_element(weights.begin(), weights.end()) - weights.begin());
  const int nc = num_components_;
  for (int k = 0; k < ne; ++k) {
    if (k == ref) continue;
    std::vector<double> diff(nc, 0.0);
    std::vector<int> count(nc, 0);
    for (int t = 0; t < nt; ++t) {
      diff[triangle_component_[t]] += split[ref][t].angle - split[k][t].angle;
      ++count[triangle_component_[t]];
    }
    for (int t = 0; t < nt; ++t) {
      const int c = triangle_component_[t];
      split[k][t].angle += kTwoPi * std::round(diff[c] / count[c] / kTwoPi);
    }
  }

  std::vector<Eigen::Matrix2d> target(nt);
  for (int t = 0; t < nt; ++t) {
    double angle = 0;
    Eigen::Matrix2d stretch = Eigen::Matrix2d::Zero();
    for (int k = 0; k < ne; ++k) {
      angle += weights[k] * split[k][t].angle;
      stretch += weights[k] * split[k][t].stretch;
    }
    target[t] = rotation(angle) * stretch;
  }
  Points guess = Points::Zero(nv, 2);
  for (int k = 0; k < ne; ++k) guess += weights[k] * local[k];
  Points out = solve(target, guess);

  // Translation: each component's centroid goes to the weighted mean of the examples' centroids,
  // which is the centroid of the linear blend `guess`.
  Eigen::MatrixXd shift = Eigen::MatrixXd::Zero(nc, 2);
  std::vector<int> count(nc, 0);
  for (int v = 0; v < nv; ++v) {
    shift.row(vertex_component_[v]) += guess.row(v) - out.row(v);
    ++count[vertex_component_[v]];
  }
  for (int v = 0; v < nv; ++v) out.row(v) += shift.row(vertex_component_[v]) / count[vertex_component_[v]];
  return out;
}

cv::Mat blend_fields(const std::vector<cv::Mat>& fields, const std::vector<double>& weights, cv::Rect roi) {
  cv::Mat out;
  blend_fields(fields, weights, roi, out);
  return out;
}

void blend_fields(const std::vector<cv::Mat>& fields, const std::vector<double>& weights, cv::Rect roi, cv::Mat& out) {
  if (fields.empty()) throw bad("fields", "empty vote (no residual fields to blend)");
  if (weights.size() != fields.size())
    throw bad("weights", "has " + std::to_string(weights.size()) + " entries for " + std::to_string(fields.size()) + " fields");
  check_blend_weights(weights);
  for (size_t k = 0; k < fields.size(); ++k) {
    if (fields[k].type() != CV_32FC2)
      throw bad("fields[" + std::to_string(k) + "]", "must be H x W x 2 float32");
    if (fields[k].size() != fields[0].size())
      throw bad("fields[" + std::to_string(k) + "]", "size differs from fields[0]");
  }
  const cv::Rect full(0, 0, fields[0].cols, fields[0].rows);
  if (roi.empty()) roi = full;
  if ((roi & full) != roi) throw bad("roi", "lies outside the fields");
  out.create(roi.size(), CV_32FC2);
  const int ne = static_cast<int>(fields.size()), n = 2 * roi.width;
#pragma omp parallel
  {
    std::vector<double> acc(n);
#pragma omp for schedule(static)
    for (int y = 0; y < roi.height; ++y) {
      std::fill(acc.begin(), acc.end(), 0.0);
      for (int k = 0; k < ne; ++k) {
        const float* f = fields[k].ptr<float>(roi.y + y) + 2 * roi.x;
        const double w = weights[k];
        for (int i = 0; i < n; ++i) acc[i] += std::isfinite(f[i]) ? w * f[i] : 0.0;
      }
      float* o = out.ptr<float>(y);
      for (int i = 0; i < n; ++i) o[i] = static_cast<float>(acc[i]);
    }
  }
}

cv::Mat blend_textures(const std::vector<cv::Mat>& textures, const std::vector<double>& weights, cv::Rect roi) {
  cv::Mat out;
  blend_textures(textures, weights, roi, out);
  return out;
}

void blend_textures(const std::vector<cv::Mat>& textures, const std::vector<double>& weights, cv::Rect roi,
                    cv::Mat& out) {
  if (textures.empty()) throw bad("textures", "empty vote (no textures to blend)");
  if (weights.size() != textures.size())
    throw bad("weights", "has " + std::to_string(weights.size()) + " entries for " + std::to_string(textures.size()) + " textures");
  check_blend_weights(weights);
  for (size_t k = 0; k < textures.size(); ++k) {
    const std::string name = "textures[" + std::to_string(k) + "]";
    if (textures[k].type() != CV_8UC4 && textures[k].type() != CV_32FC4)
      throw bad(name, "must be H x W x 4 RGBA, uint8 or float32");
    if (textures[k].size() != textures[0].size()) throw bad(name, "size differs from textures[0]");
  }
  const cv::Rect full(0, 0, textures[0].cols, textures[0].rows);
  if (roi.empty()) roi = full;
  if ((roi & full) != roi) throw bad("roi", "lies outside the textures");
  out.create(roi.size(), CV_32FC4);
  const int ne = static_cast<int>(textures.size()), w = roi.width;
#pragma omp parallel
  {
    std::vector<float> acc(4 * w);  // premultiplied r, g, b and alpha, weighted
#pragma omp for schedule(static)
    for (int y = 0; y < roi.height; ++y) {
      std::fill(acc.begin(), acc.end(), 0.0f);
      for (int k = 0; k < ne; ++k) {
        const float wk = static_cast<float>(weights[k]);
        if (textures[k].depth() == CV_8U) {
          const uchar* p = textures[k].ptr<uchar>(roi.y + y) + 4 * roi.x;
          const float s = wk / (255.0f * 255.0f);
          for (int x = 0; x < w; ++x) {
            const float a = p[4 * x + 3];
            acc[4 * x + 0] += s * a * p[4 * x + 0];
            acc[4 * x + 1] += s * a * p[4 * x + 1];
            acc[4 * x + 2] += s * a * p[4 * x + 2];
            acc[4 * x + 3] += wk * a * (1.0f / 255.0f);
          }
        } else {
          const float* p = textures[k].ptr<float>(roi.y + y) + 4 * roi.x;
          for (int x = 0; x < w; ++x) {
            const float wa = wk * p[4 * x + 3];
            acc[4 * x + 0] += wa * p[4 * x + 0];
            acc[4 * x + 1] += wa * p[4 * x + 1];
            acc[4 * x + 2] += wa * p[4 * x + 2];
            acc[4 * x + 3] += wa;
          }
        }
      }
      cv::Vec4f* o = out.ptr<cv::Vec4f>(y);
      for (int x = 0; x < w; ++x) {
        const float a = acc[4 * x + 3];
        o[x] = a > 0 ? cv::Vec4f(acc[4 * x] / a, acc[4 * x + 1] / a, acc[4 * x + 2] / a, a) : cv::Vec4f(0, 0, 0, 0);
      }
    }
  }
}

}  // namespace toonsynth
