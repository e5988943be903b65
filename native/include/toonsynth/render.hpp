// Posing the blended puppet on the stylized target skeleton, rendering its layers, and the two
// synthesis guides G_seg and G_app (paper 3.2 "Synthesis of Appearance").
//
// Plain arrays only: meshes as in blend.hpp, images as cv::Mat, skeletons as J x 2 joint positions
// (output pixels, y down; NaN = joint absent) + parent indices (-1 = root).
#pragma once

#include <opencv2/core.hpp>
#include <vector>

#include "toonsynth/blend.hpp"
#include "toonsynth/progress.hpp"

namespace toonsynth {

// A layer pinned to a skeleton joint at a template-space point.
struct LayerAttachment {
  int joint = 0;
  Eigen::Vector2d point = Eigen::Vector2d::Zero();
};

// Two layers meant to stay joined: point_a on layer_a and point_b on layer_b (template space).
struct LayerJunction {
  int layer_a = 0, layer_b = 0;
  Eigen::Vector2d point_a = Eigen::Vector2d::Zero(), point_b = Eigen::Vector2d::Zero();
};

// One layer of the template puppet as the blend/pose/render stages need it.
struct PuppetLayer {
  MeshVertices rest;                        // template-space lattice vertices (V x 2)
  MeshTriangles triangles;                  // T x 3
  std::vector<LayerAttachment> attachments; // at least one
  cv::Mat texture;                          // template RGBA (CV_8UC4/CV_32FC4, straight), template canvas size
  cv::Mat sublabels;                        // optional CV_8UC1 sub-label map (0..14), template canvas size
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
Similarity2 layer_frame(const std::vector<LayerAttachment>& attachments, const MeshVertices& template_joints,
                        const MeshVertices& joints, const std::vector<int>& parents, bool allow_scale);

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
  // template_joints: J x 2 joint positions in template space (NaN where the puppet has none).
  // Throws std::invalid_argument (naming the layer / junction) on bad input.
  PuppetPoser(std::vector<PuppetLayer> layers, std::vector<LayerJunction> junctions, MeshVertices template_joints,
              std::vector<int> parents, PoseOptions options = {});

  int num_layers() const { return static_cast<int>(layers_.size()); }
  const PuppetLayer& layer(int l) const { return layers_[l]; }
  const BlendSolver& solver(int l) const { return layers_data_[l].solver; }
  const PoseOptions& options() const { return options_; }

  // The inverse bone frame of layer l in a skeleton pose: maps that frame's mesh into template-aligned
  // local coordinates (the to_local argument of BlendSolver::blend).
  Similarity2 to_local(int l, const MeshVertices& joints) const;

  // Poses local-frame layer meshes (one per layer, e.g. the blend results, or the rest meshes) onto
  // a target skeleton: bone frames, then ARAP iterations that keep each layer's local shape while
  // pulling attachments onto their joints and junction points together. Returns meshes in output pixels.
  // offsets (optional, see blend_offsets) are kept; without them attachments go onto their joints and
  // junction points onto each other.
  std::vector<MeshVertices> pose(const std::vector<MeshVertices>& local, const MeshVertices& target_joints,
                                 const PoseOffsets* offsets = nullptr) const;

  // The weighted mean offsets of K voted examples: meshes [layer][k] in source-frame pixels,
  // source_joints[k] their skeletons S_p(k) (J x 2), weights summing to 1.
  PoseOffsets blend_offsets(const std::vector<std::vector<MeshVertices>>& meshes,
                            const std::vector<MeshVertices>& source_joints, const std::vector<double>& weights) const;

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
  Eigen::Vector2d point_on(int l, const Constraint& c, const MeshVertices& v) const;

  std::vector<PuppetLayer> layers_;
  std::vector<LayerData> layers_data_;
  std::vector<LayerJunction> junctions_;
  std::vector<std::pair<Constraint, Constraint>> junction_constraints_;
  MeshVertices template_joints_;
  std::vector<int> parents_;
  PoseOptions options_;
};

// One painted exemplar frame's layer, sampled where the renderer needs it (the lazy rectified texture
// P_t(x) = S(M(x)), read through one interpolation instead of being resampled onto the template grid first).
struct ExemplarLayer {
  cv::Mat image;               // frame-space RGBA (CV_8UC4 / CV_32FC4, straight) crop of the painted layer
  cv::Point origin{0, 0};      // frame pixel of image(0, 0)
  cv::Mat map;                 // CV_32FC2 composed_map of this frame's P_d and P_r over the layer's grid
  cv::Mat sublabels;           // optional CV_8UC1 (0..14) the size of image: the frame's own sub-labels
  cv::Mat painted_sum;         // optional integral image of image's alpha > 0 (exemplar_layer fills it; the
                               // renderer computes it per call otherwise)
};

// A painted frame's layer as the renderer samples it: the layer image cut to its painted pixels' box
// (+1 px for the bilinear taps), its optional sub-labels (any integer type, clipped to the palette's
// 0..14) cut alike, and the composed map of the frame's P_d (`deformed`) and P_r (`field`, over `crop`)
// at the template pixels of `crop`. The images may be views of the caller's memory: only the box is
// copied. Throws std::invalid_argument on a wrong type or size.
ExemplarLayer exemplar_layer(const PuppetLayer& layer, const cv::Mat& frame_layer, const cv::Mat& frame_sublabels,
                             const MeshVertices& deformed, cv::Rect crop, const cv::Mat& field = cv::Mat());

// One layer to rasterise: its template mesh posed into the output frame, and what to sample.
struct LayerDraw {
  const MeshVertices* rest = nullptr;       // template-space vertices
  const MeshTriangles* triangles = nullptr;
  MeshVertices posed;                       // output-frame vertices (same rows as rest)
  cv::Mat texture;                          // RGBA CV_8UC4/CV_32FC4 straight alpha (unused with exemplars)
  cv::Point texture_origin{0, 0};           // template pixel of texture(0, 0)
  cv::Mat residual;                         // optional CV_32FC2 field u (template(x) ~ rectified(x + u(x)))
  cv::Point residual_origin{0, 0};
  cv::Mat sublabels;                        // optional CV_8UC1 (template canvas, origin 0), values 0..14
  int layer_index = 0;                      // puppet layer number, for the label id
  cv::Rect grid;                            // template pixels whose images are drawn (empty = rest mesh box)
  // Optional: instead of `texture`, the weighted exemplar layers (maps over `grid`; weights sum to 1).
  std::vector<const ExemplarLayer*> exemplars;
  std::vector<double> exemplar_weights;
};

// The composed map M(x) = P(x + u(x)) of a layer at the template pixel centres of `grid`: P is the
// piecewise-affine map of the rest mesh onto `deformed`, u the optional residual field (origin
// field_origin, zero outside it). CV_32FC2 (x, y) output positions; off the mesh the nearest triangle's
// affine map is extended (up to 32 px), NaN beyond.
// Rendering and rectification share it, so a frame rendered with its own P_d, P_r lands exactly.
cv::Mat composed_map(const MeshVertices& rest, const MeshTriangles& triangles, const MeshVertices& deformed,
                     cv::Rect grid, const cv::Mat& field = cv::Mat(), cv::Point field_origin = {0, 0});

struct RenderResult {
  cv::Mat rgba;    // CV_32FC4, straight alpha, layers composited back to front
  cv::Mat labels;  // CV_32SC1: 0 background, else label_id(layer, sublabel) of the top layer
};

// Label id of a layer / sub-label: 1 + 16 * layer + sublabel (layer 0..31, sublabel 0..14), so ids
// are 1..511; throws std::invalid_argument outside those ranges.
int label_id(int layer, int sublabel);

// Rasterises the layers in the given order (back to front) into an output of `size`. A layer is drawn
// as the fine mesh of its template pixel grid moved by composed_map (posed mesh after the residual):
// each output pixel inside a moved grid triangle shows the template point x under it -- the texture
// (bilinear) at x, or the exemplars sampled at their own maps' images of x -- and is labelled where
// that sample's alpha >= 0.5 (sub-label, nearest: the template's at x, or with exemplars the heaviest
// exemplar's own at its image of x -- none when that frame has none, as in its own guide). Where a folded layer covers a pixel twice, the more
// opaque sample wins (the first on a tie), so the result is the same on any thread count.
// The second form reuses out's buffers when their size matches (no fresh pages per frame).
RenderResult render_layers(const std::vector<LayerDraw>& layers, cv::Size size);
void render_layers(const std::vector<LayerDraw>& layers, cv::Size size, RenderResult& out);

// G_seg: the label image in colour (CV_8UC3 RGB). Background is black; label n = 1..511 gets channel
// values 31 + 32 * digit from the octal digits of n spread over R, G, B (bits 0,3,6 -> R, 1,4,7 -> G,
// 2,5,8 -> B), so any two labels differ by >= 32 levels in some channel and from the background by
// >= 31 in every channel. Throws std::invalid_argument on a label outside 0..511.
cv::Mat segmentation_guide(const cv::Mat& labels);
void segmentation_guide(const cv::Mat& labels, cv::Mat& out);  // reuses out's buffer

// G_app: the joint bilateral filter of an RGBA image (CV_32FC4 straight) with the joint image G_seg,
// evaluated per label so that two labels never mix. G_seg is constant inside a label, so with the
// other labels masked out the range kernel is 1 everywhere that still counts and the filter reduces
// exactly to a normalised Gaussian of std sigma_space (window +-3 sigma) restricted to the pixel's own
// label -- for any sigma_intensity. Filtered in premultiplied alpha; output CV_32FC4 straight alpha,
// zero on the background. sigma_space <= 0 returns the input unfiltered (background zeroed).
cv::Mat appearance_guide(const cv::Mat& rgba, const cv::Mat& labels, double sigma_space = 5.0);
void appearance_guide(const cv::Mat& rgba, const cv::Mat& labels, double sigma_space, cv::Mat& out);  // reuses out

// Labels and composite of a segmented exemplar frame: layers (RGBA, straight, all one size) back to
// front; a pixel's label is that of the top layer with alpha >= 0.5 (sub-labels optional, per layer).
RenderResult composite_layers(const std::vector<cv::Mat>& layers, const std::vector<cv::Mat>& sublabels = {});

// The paper's ablation (section 4): what the target frame's puppet is made of.
enum class BlendMode {
  SkeletonOnly,      // template meshes posed by the skeleton, template textures
  ArapBlend,         // + N-way ARAP blend of P_d
  ArapBlendResidual, // + linear blend of the residual fields P_r
  Full,              // + blended rectified textures P_t
};

// The voted source frames of one target frame, per layer and example.
struct VotedFrames {
  std::vector<double> weights;                       // K, summing to 1
  // Optional [layer][k], each summing to 1: a layer's own weights over the same K frames (split body:
  // a layer blends the vote of its body half). Empty = `weights` for every layer.
  std::vector<std::vector<double>> layer_weights;
  std::vector<MeshVertices> source_joints;           // K stylized source skeletons S_p(i), J x 2
  std::vector<std::vector<MeshVertices>> meshes;     // [layer][k] P_d in source-frame pixels
  std::vector<std::vector<cv::Mat>> residuals;       // [layer][k] CV_32FC2 (needed from ArapBlendResidual)
  std::vector<std::vector<cv::Mat>> textures;        // [layer][k] rectified RGBA (needed for Full)
  // Optional, one per layer: residuals[l][k] and textures[l][k] cover only this template-space
  // rectangle (the analysis keeps each layer's crop, not the whole canvas, to bound memory).
  // Empty = they are full template-canvas images.
  std::vector<cv::Rect> crops;
  // Optional, for Full mode: [layer][k] the painted layers with their composed maps (over crops[l], or
  // the template canvas without crops). Given, they replace `textures`: P_t is sampled, not resampled.
  std::vector<std::vector<ExemplarLayer>> exemplars;
};

struct GuideOptions {
  BlendMode mode = BlendMode::Full;
  cv::Size size;                 // output frame size
  double sigma_space = 5.0;      // G_app smoothing (the user's "boiling" control)
  std::vector<int> draw_order;   // back to front; empty = layer index order
};

struct TargetGuides {
  std::vector<MeshVertices> posed;  // per layer, output pixels
  std::vector<cv::Mat> textures;    // per layer blended rectified texture P^_t (Full mode), CV_32FC4 straight,
  std::vector<cv::Mat> residuals;   // and residual P^_r (from ArapBlendResidual), CV_32FC2, both over
  std::vector<cv::Rect> rois;       // this template-space rectangle (the layer's mesh box + 2 px)
  RenderResult render;              // blended texture rendered (rgba) and labels
  cv::Mat seg;                      // G_seg CV_8UC3
  cv::Mat app;                      // G_app CV_32FC4 straight alpha
};

// Blend + pose + render + both guides for one target frame (stylized target skeleton given).
TargetGuides target_guides(const PuppetPoser& poser, const VotedFrames& vote, const MeshVertices& target_joints,
                           const GuideOptions& options, const Progress& progress = {});
// The same, reusing the buffers of a previous frame's result (same size): the per-frame loop form.
// Its images are overwritten in place, so clone() whatever of the previous frame is still needed.
void target_guides(const PuppetPoser& poser, const VotedFrames& vote, const MeshVertices& target_joints,
                   const GuideOptions& options, TargetGuides& out, const Progress& progress = {});

}  // namespace toonsynth
