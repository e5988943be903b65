// Posing the blended puppet on the stylized target skeleton (paper 3.2 "Synthesis of Appearance"):
// each layer's bone frame, then ARAP iterations that keep the layer's shape while attachments follow
// their joints and junctions stay closed.
//
// Meshes and skeletons are Points (points.hpp): skeletons J x 2 joint positions (output pixels, y down;
// NaN = joint absent) + parent indices (-1 = root).
#pragma once

#include <memory>
#include <opencv2/core.hpp>
#include <utility>
#include <vector>

#include "toonsynth/blend.hpp"
#include "toonsynth/puppet.hpp"
#include "toonsynth/registration.hpp"

namespace toonsynth {

// One layer of the template puppet as the blend/pose/render stages need it: its lattice mesh, its
// attachments (Attachment, puppet.hpp) and its template images.
struct PuppetLayer {
  Points rest;                          // template-space lattice vertices (V x 2)
  Triangles triangles;                  // T x 3
  std::vector<Attachment> attachments;  // at least one
  cv::Mat texture;                      // template RGBA (CV_8UC4/CV_32FC4, straight), template canvas size
  cv::Mat sublabels;                    // optional CV_8UC1 sub-label map (0..14), template canvas size
};

struct PoseOptions {
  bool allow_scale = false;        // similarity bone frames (uniform scale) instead of rigid ones
  int iterations = 6;              // ARAP local/global iterations after the bone-frame placement
  double attachment_weight = 100;  // soft-constraint weights, relative to the mean Laplacian diagonal
  double junction_weight = 100;
};

// A layer's bone frame in a skeleton: the rigid (or similarity) fit of its attachment points onto
// those joints' positions. A layer with one attachment also uses that joint's parent (or, at the
// root, its first child) from template_joints so the frame has a direction.
Similarity2 layer_frame(const std::vector<Attachment>& attachments, const Points& template_joints,
                        const Points& joints, const std::vector<int>& parents, bool allow_scale);

// Where the voted examples put each attachment point and junction relative to the skeleton, in bone-local
// (template-aligned) coordinates. Posing keeps these offsets instead of pulling every layer onto the
// shared joint: a frame posed on its own stylized skeleton S_p is then its own P_d again.
struct PoseOffsets {
  std::vector<std::vector<Eigen::Vector2d>> attachments;  // [layer][attachment]: point - joint
  std::vector<Eigen::Vector2d> junctions;                 // [junction]: point_a - point_b, layer_a's frame
};

// Everything per puppet that is prefactored once and reused for every frame: the ARAP blend solver
// of each layer and the pose system (Laplacian + attachment and junction soft constraints).
class PuppetPoser {
 public:
  // The prepared puppet's layers (its lattice meshes, attachments, images; sub-labels 0..14) and
  // junctions, on its template skeleton (template_joints(puppet)); parents: one per joint (-1 = root).
  PuppetPoser(const PreparedPuppet& prepared, std::vector<int> parents, PoseOptions options = {});
  // Layers with meshes of their own. template_joints: J x 2 joint positions in template space (NaN where
  // the puppet has none). Both throw std::invalid_argument (naming the layer / junction) on bad input.
  PuppetPoser(std::vector<PuppetLayer> layers, std::vector<Junction> junctions, Points template_joints,
              std::vector<int> parents, PoseOptions options = {});

  int num_layers() const { return static_cast<int>(layers_.size()); }
  const PuppetLayer& layer(int l) const { return layers_[l]; }
  const BlendSolver& solver(int l) const { return layers_data_[l].solver; }
  const PoseOptions& options() const { return options_; }

  // The inverse bone frame of layer l in a skeleton pose: maps that frame's mesh into template-aligned
  // local coordinates (the to_local argument of BlendSolver::blend).
  Similarity2 to_local(int l, const Points& joints) const;

  // Poses local-frame layer meshes (one per layer, e.g. the blend results, or the rest meshes) onto
  // a target skeleton: bone frames, then ARAP iterations that keep each layer's local shape while
  // pulling attachments onto their joints and junction points together. Returns meshes in output pixels.
  // offsets (optional, see blend_offsets) are kept; without them attachments go onto their joints and
  // junction points onto each other.
  std::vector<Points> pose(const std::vector<Points>& local, const Points& target_joints,
                                 const PoseOffsets* offsets = nullptr) const;

  // The weighted mean offsets of K voted examples: meshes [layer][k] in source-frame pixels,
  // source_joints[k] their skeletons S_p(k) (J x 2), weights summing to 1.
  PoseOffsets blend_offsets(const std::vector<std::vector<Points>>& meshes,
                            const std::vector<Points>& source_joints, const std::vector<double>& weights) const;

 private:
  struct Constraint {
    int triangle;
    Eigen::Vector3d weights;
  };
  struct LayerData {
    BlendSolver solver;
    std::vector<Constraint> attachment;  // one per attachment
    std::shared_ptr<const Eigen::SimplicialLLT<Eigen::SparseMatrix<double>>> factor;
    double regularisation = 0, attachment_lambda = 0, junction_lambda = 0;
  };
  Eigen::Vector2d point_on(int l, const Constraint& c, const Points& v) const;

  std::vector<PuppetLayer> layers_;
  std::vector<LayerData> layers_data_;
  std::vector<Junction> junctions_;
  std::vector<std::pair<Constraint, Constraint>> junction_constraints_;
  Points template_joints_;
  std::vector<int> parents_;
  PoseOptions options_;
};

}  // namespace toonsynth
