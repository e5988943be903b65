// Layered ARAP registration of the template puppet to one segmented exemplar frame -> P_d(i), and the
// stylized skeleton S_p(i) (paper 3.1 "Registration", Sýkora et al. 2009 with one mesh per layer).
// Frames are independent: register_frame is a pure function of (prepared puppet,
// frame layers, S_o(i), pins), so frames run in parallel and one frame can be re-run alone.
#pragma once

#include <Eigen/Core>
#include <opencv2/core.hpp>
#include <vector>

#include "toonsynth/progress.hpp"
#include "toonsynth/puppet.hpp"

namespace toonsynth {

struct RegistrationParams {
  int levels = 3;                 // multi-resolution levels; level l samples every 2^l px
  int search_radius = 2;          // push candidates t in [-r, r]^2 * 2^l at the coarsest level ...
  int fine_search_radius = 2;     // ... and at the finer ones (1: fewer candidates, a little less exact)
  int regularize_passes = 3;      // shape-matching passes per push (stiffness), 1..3
  int max_iterations = 50;        // per level
  int untangle_passes = 32;       // at the end, up to this many local shape-matching passes where
                                  // cells are flipped (a lattice without flips is left as it is)
  double stop_push = 0.25;        // a level stops when the push (net motion of the pushed vertices
                                  // over one push + regularisation, its stop_quantile over vertices)
                                  // stays below this (px) ...
  int stop_count = 3;             // ... for this many iterations in a row
  double stop_quantile = 0.9;     // 0.5 = median push, 1 = largest push
  // Convergence on the data term: a level also stops once its data cost (the mean matching cost of
  // its blocks where the lattice has them, before each push) has not improved on the level's lowest for
  // this many pushes in a row (0 = off).
  int stall_count = 3;
  double displacement_penalty = 0.002;  // cost per pixel of |t|, breaks ties toward no motion
  double color_weight = 0.5;      // weight of the premultiplied-luminance SAD next to alpha SAD
  double label_weight = 1.0;      // weight of the sub-label mismatch (used when both sides have labels)
  double edge_threshold = 0.05;   // blocks whose features vary less than this are skipped
  // Confidence of a push by direction (the aperture problem): a block sees a shift only across the
  // structure it holds. With the block's structure tensor (feature gradients, mapped into the frame)
  // having eigenvalues l_max >= l, the push along each eigenvector is scaled by l / (l + damping l_max):
  // a block on a straight outline or a flat stripe keeps its push across it and loses the one along
  // it (where its cost is flat and the match a coin toss that accumulates into a slide). 0 = off.
  double aperture_damping = 0.1;
  // A junction holds in a frame only where the frame shows the two parts joined: after the affine
  // start (each layer fitted to its own painted alpha), its two points must lie within this many
  // pixels. Parts the artist moved apart are left apart. A point that lies under a layer in front on one
  // of the two layers (a cut part's end, whose paint cannot say how long the part is) is measured from
  // the cut part's seen middle instead: within the tolerance across its long axis and a stretch of
  // [1/1.25, 1.25] along it, and the cut part is then stretched along its axis to the other point (where
  // its seen paint does not disagree). <= 0: every junction always holds.
  double junction_tolerance = 8.0;
  // Per-layer affine pre-alignment of the template layer's alpha onto the frame layer's (ECC, from the
  // skeleton's start), kept as the layer's reference shape for the shape matching: a layer painted
  // stretched or squashed as a whole is then not pulled back to its template proportions, and a long
  // part whose outline shows nothing along its axis starts where its ends say.
  bool affine_start = true;
  bool affine_reference = true;      // keep the fitted linear part as the reference shape (else: start only)
  double affine_max_stretch = 1.35;  // accepted singular values of the fitted linear part: [1/s, s] x the start's scale
  // A long layer the frame shows cut (an end may lie under a layer in front), half or more of it seen,
  // takes its length in the affine start from the outline it shows: its rigid fit stretched along its
  // long axis (within 20 %) where a clear peak of the seen correlation says so (a seen sliver of an end).
  bool outline_stretch = true;
  // A layer the frame shows cut (its ends may lie under a layer in front) and painted with texture takes
  // its length in the affine start from that texture, not only from its alpha: an affine ECC on its
  // luminance times alpha over the seen pixels, of which the stretch along its long axis is kept.
  bool texture_stretch = true;
};

// A manual drag: vertex `vertex` of layer `layer` is held at `position` (frame pixels).
struct Pin {
  int layer = -1, vertex = -1;
  Eigen::Vector2d position = Eigen::Vector2d::Zero();
};

// Everything registration needs from the template, computed once per puppet.
struct PreparedPuppet {
  Puppet puppet;
  std::vector<LatticeMesh> meshes;
  std::vector<std::vector<CellPoint>> attachment_at;        // per layer, per attachment
  // Per layer, per attachment: its weight in S_p, 1 / (1 + (d / s)^2) with d its distance (px) from the
  // layer's painted pixels and s = max(cell, 2 % of the canvas): a point far outside a layer (a skirt's
  // "neck") says little about where that joint is.
  std::vector<std::vector<double>> attachment_weight;
  std::vector<std::pair<CellPoint, CellPoint>> junction_at;  // per junction (on layer_a, on layer_b)
  // Per layer: its paint varies inside (a luminance spread of 2.5 grey levels or more over its
  // interior), so a frame that shows it cut can say its length (RegistrationParams::texture_stretch).
  std::vector<char> textured;
  // Per layer and level: template features (alpha, premultiplied luminance, label code) over a
  // region of interest of the canvas starting at roi_origin.
  std::vector<std::vector<cv::Mat>> features;
  std::vector<cv::Point> roi_origin;
  std::vector<std::vector<std::vector<std::pair<int, int>>>> vertex_cells;  // per layer, per vertex: (cell, corner)
  int levels = 0;
};

// Validates the puppet (see validate_puppet) and builds its meshes; cell_size <= 0 = automatic.
PreparedPuppet prepare_puppet(const Puppet& puppet, int cell_size = 0, int levels = RegistrationParams{}.levels);

struct FrameRegistration {
  std::vector<Points> deformed;   // P_d(i): per layer, deformed lattice vertices in frame pixels
  Points stylized_joints;          // S_p(i): J x 2, NaN for joints no layer is attached to
  int iterations = 0;              // pushes over all levels
  double final_mean_push = 0;      // px, the push measure of the last iteration (see stop_push)
  std::vector<int> level_iterations;  // pushes per level, coarsest first
  std::vector<Eigen::Matrix2d> reference;  // per layer, the shape matching's reference linear part (identity = rigid)
  std::vector<bool> junction_held;         // per junction: whether the frame showed its parts joined
  // Per layer, CV_8U of the frame's size: how much of each frame pixel the layer does not show because
  // a layer in front covers it (a layer the frame shows cut there); empty for a layer painted whole.
  std::vector<cv::Mat> hidden;
};

// Registers the puppet to one frame. frame_layers: one H' x W' CV_8UC4 image per puppet layer (same
// order; an all-transparent layer is allowed and just follows its neighbours); frame_labels: empty or
// one CV_32S map per layer (empty Mat = none). source_joints: S_o(i), J x 2 (NaN rows = missing).
// init: empty for the skeleton-driven similarity start, else per-layer vertices (e.g. the previous
// frame's result). Throws std::invalid_argument on mismatched inputs, Cancelled when cancelled.
FrameRegistration register_frame(const PreparedPuppet& prepared, const std::vector<cv::Mat>& frame_layers,
                                 const std::vector<cv::Mat>& frame_labels, const Points& source_joints,
                                 const std::vector<Pin>& pins, const RegistrationParams& params = {},
                                 const std::vector<Points>& init = {}, const Progress& progress = {});

// The start of register_frame: each layer placed by the least-squares similarity from its template
// attachments onto source_joints (layers without usable attachments use the fit of all of them).
std::vector<Points> initial_deformation(const PreparedPuppet& prepared, const Points& source_joints);

// S_p from deformed vertices: every joint is the mean of the deformed attachment points on it, weighted
// by PreparedPuppet::attachment_weight.
Points stylized_joints(const PreparedPuppet& prepared, const std::vector<Points>& deformed);

}  // namespace toonsynth
