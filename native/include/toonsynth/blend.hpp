// Blending the voted source frames of one target frame (paper 3.2):
// N-way ARAP interpolation of the coarse layer meshes P_d (Baxter et al. 2009), linear blend of the
// residual fields P_r and of the rectified textures P_t (premultiplied alpha).
//
// Everything here works on plain arrays so it does not depend on the puppet's own types:
// meshes are V x 2 vertices (template-space pixels) + T x 3 triangles, images are cv::Mat.
#pragma once

#include <Eigen/Core>
#include <Eigen/SparseCholesky>
#include <opencv2/core.hpp>
#include <memory>
#include <utility>
#include <vector>

#include "toonsynth/points.hpp"

namespace toonsynth {

// x -> scale * R(angle) * x + translation. Used for bone frames (rigid when scale == 1).
struct Similarity2 {
  double scale = 1.0;
  double angle = 0.0;  // radians; positive turns +x towards +y (clockwise on screen, y is down)
  Eigen::Vector2d translation = Eigen::Vector2d::Zero();

  Eigen::Vector2d apply(const Eigen::Vector2d& p) const;
  Points apply(const Points& v) const;
  Similarity2 inverse() const;
};

// Least-squares rigid (allow_scale false) or similarity fit mapping the rows of `from` onto the rows
// of `to` (N x 2 each, N >= 1; with N == 1 only the translation is fitted). Rows with NaN are skipped.
Similarity2 fit_similarity(const Points& from, const Points& to, bool allow_scale);

// Throws std::invalid_argument unless weights are non-empty, finite, >= 0 and sum to 1 (+-1e-6).
void check_blend_weights(const std::vector<double>& weights, const char* name = "weights");

// Per-triangle piecewise-affine gradient of a rest mesh, and the polar split of a deformation of it.
struct TriangleRotationStretch {
  double angle;            // theta of A = R(theta) S, made consistent over the mesh (no 2*pi jumps)
  Eigen::Matrix2d stretch; // S (symmetric when det A > 0)
};

// N-way ARAP interpolation for one layer's mesh. Built once from the rest (template) mesh; the
// least-squares system  min sum_t area_t |grad V - A_t|^2  (the cotangent Laplacian) is factored
// once in the constructor and only back-substituted per blend() call.
class BlendSolver {
 public:
  // rest: V x 2 template-space vertices; triangles: T x 3 indices into rest (any consistent
  // orientation). Throws std::invalid_argument on bad indices or degenerate (zero-area) triangles.
  BlendSolver(const Points& rest, const Triangles& triangles);

  int num_vertices() const { return static_cast<int>(rest_.rows()); }
  int num_triangles() const { return static_cast<int>(triangles_.rows()); }
  const Points& rest() const { return rest_; }
  const Triangles& triangles() const { return triangles_; }

  // Blend K example deformations (each V x 2, same topology as the rest mesh) with weights summing
  // to 1. When to_local is given (K entries), example k is first mapped by to_local[k] (e.g. the
  // inverse of its bone frame) so that the limb's global rotation is factored out; the result is
  // then in that local frame. Rotation angles are made consistent across examples relative to the
  // example of largest weight. Each connected mesh component is translated so its vertex centroid
  // is the weighted mean of the examples' centroids. When example_triangles is given (K entries) each
  // must equal the rest triangles. Throws std::invalid_argument on bad input (empty vote, weights
  // not summing to 1, a different vertex count or triangle list = a different topology, NaN).
  Points blend(const std::vector<Points>& examples, const std::vector<double>& weights,
                     const std::vector<Similarity2>& to_local = {},
                     const std::vector<Triangles>& example_triangles = {}) const;

  // Polar split of every triangle of one deformation (angles consistent over the mesh).
  std::vector<TriangleRotationStretch> rotation_stretch(const Points& deformed) const;

  // The piecewise-affine gradient of a deformation: T 2x2 matrices A_t with A_t (p_i - p_0) = v_i - v_0.
  std::vector<Eigen::Matrix2d> gradients(const Points& deformed) const;

  // Points minimising sum_t area_t |grad V - target_t|^2 (+ a 1e-9-relative pull towards guess,
  // which only fixes the free translation); translation is the caller's business.
  Points solve(const std::vector<Eigen::Matrix2d>& target_gradients, const Points& guess) const;

  // The pieces of that system, for solvers that add constraints (posing): the V x V Laplacian
  // L = sum_t area_t D_t D_t^T, and the right-hand side sum_t area_t D_t target_t^T (V x 2).
  const Eigen::SparseMatrix<double>& laplacian() const { return laplacian_; }
  Eigen::MatrixXd gradient_rhs(const std::vector<Eigen::Matrix2d>& target_gradients) const;

  // Barycentric location (triangle, weights) of a template-space point: the containing triangle,
  // else the nearest one with extrapolated weights (its affine map extended).
  std::pair<int, Eigen::Vector3d> locate(const Eigen::Vector2d& p) const;

  // Connected component id of every vertex (triangles sharing a vertex are connected), and count.
  const std::vector<int>& vertex_component() const { return vertex_component_; }
  int num_components() const { return num_components_; }

 private:
  Points rest_;
  Triangles triangles_;
  std::vector<Eigen::Matrix2d> inverse_edges_;  // (p1 - p0, p2 - p0)^-1 per triangle
  std::vector<double> areas_;
  std::vector<std::vector<int>> triangle_neighbours_;  // across shared edges
  std::vector<int> vertex_component_;
  std::vector<int> triangle_component_;
  int num_components_ = 0;
  double regularisation_ = 0;
  // Shared and immutable after construction, so solvers copy cheaply and solve from many threads.
  std::shared_ptr<const Eigen::SimplicialLLT<Eigen::SparseMatrix<double>>> factor_;
  Eigen::SparseMatrix<double> laplacian_;
  Eigen::SparseMatrix<double> divergence_;  // G^T W^(1/2): stacked sqrt(area)-scaled gradient rows -> rhs
};

// Sum_k w_k u_k of residual fields (H x W x 2 CV_32FC2, all the same size, template space).
// NaN samples count as zero displacement (no field there). Only roi is computed (empty = all); the
// output has the roi's size. Throws std::invalid_argument.
cv::Mat blend_fields(const std::vector<cv::Mat>& fields, const std::vector<double>& weights,
                     cv::Rect roi = cv::Rect());
void blend_fields(const std::vector<cv::Mat>& fields, const std::vector<double>& weights, cv::Rect roi,
                  cv::Mat& out);  // reuses out's buffer when its size matches

// Linear blend of rectified RGBA textures (CV_8UC4 or CV_32FC4, straight alpha, all one size) in
// premultiplied alpha: rgb = sum w a rgb / sum w a, alpha = sum w a. Output: CV_32FC4 in [0,1],
// STRAIGHT alpha (rgb = 0 where alpha = 0). Only roi is computed (an empty roi means the whole
// image); the output has the roi's size. Throws std::invalid_argument.
cv::Mat blend_textures(const std::vector<cv::Mat>& textures, const std::vector<double>& weights,
                       cv::Rect roi = cv::Rect());
void blend_textures(const std::vector<cv::Mat>& textures, const std::vector<double>& weights, cv::Rect roi,
                    cv::Mat& out);  // reuses out's buffer when its size matches

}  // namespace toonsynth
