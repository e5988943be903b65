// Motion style transfer (paper 3.2, Fig. 6-7): window search, vote, applying the
// voted pose differences P_p to the target, plus two extensions the paper lists as limitations
// (section 5): keeping planted feet planted, and separate upper/lower body matches.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "toonsynth/progress.hpp"
#include "toonsynth/skeleton.hpp"

namespace toonsynth {

// Window distance of Kovar et al. 2002 with translation only. For target frame k, source frame i:
//   D(k,i) = sum_{o=-N..N} sum_j w_o w_j |(T_{k+o,j} - c_T) - (S_{i+o,j} - c_S)|^2 / sum w_o w_j
// with c the weighted centroid of each window's point cloud. Offsets outside the target are left out
// (truncated windows at the target's ends). The candidates are the source windows that cover every
// offset the target window has; the best is the champion. A source window cut short at the source's
// ends is scored on the offsets it has against every candidate scored on the same offsets, and takes
// the champion's place only if it is closer than all of them (several: the one closer by the largest
// factor). Every comparison thus has equal terms, so a short window (fewer terms, a smaller sum) no
// longer wins by being short (on real pairs 28-100 % of target frames went to the source's ends), nor
// is it barred: it wins at about its share of the windows. A cyclic source wraps and has no ends.
struct SearchOptions {
  int window_radius = 4;           // N [paper]; the source needs at least 2N+1 frames
  bool cyclic_source = false;      // source frame indices wrap (a walk cycle)
  Eigen::VectorXd joint_weights;   // w_j, J entries >= 0; empty = all 1
  Eigen::VectorXd window_weights;  // w_o, 2N+1 entries >= 0 for o = -N..N; empty = all 1 [paper]
};

struct SearchResult {
  Eigen::VectorXi best_source;  // i*(k) for each target frame; ties go to the smallest i
  Eigen::VectorXd distance;     // D(k, i*(k)) in px^2 (clamped at 0 against rounding)
};

// Exhaustive search of i*(k) for every target frame: O(T S (2N+1) J), done as one matrix product
// of centred frames per block of target frames plus per-frame norms (see motion.cpp).
// Throws std::invalid_argument on bad input (topologies differ, non-finite positions, N too large).
SearchResult search_windows(const Skeleton2D& source_skeleton, const Frames& source,
                            const Skeleton2D& target_skeleton, const Frames& target,
                            const SearchOptions& options = {}, const Progress& progress = {});

enum class VoteWeights {
  Uniform,  // every overlapping window counts the same [paper]
  Taper,    // window k' counts (N + 1 - |k - k'|) / (N + 1): the nearer window's choice dominates
};

// Per target frame, the weighted source frames of the vote: frame k gathers i*(k') + (k - k') for
// every target frame k' in [k-N, k+N]; duplicates are summed, candidates outside a non-cyclic
// source dropped, weights normalised to sum 1. T x (2N+1), row sorted by weight (descending,
// ties by source index), padded with source -1 / weight 0.
struct Vote {
  Eigen::Matrix<int32_t, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> source;
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> weight;
};

Vote vote_windows(const Eigen::VectorXi& best_source, int source_frames, int window_radius,
                  bool cyclic_source = false, VoteWeights weights = VoteWeights::Uniform);

// P_p(i) = S_p(i) - S_o(i) for every source frame.
std::vector<PoseDifference> source_pose_differences(const Skeleton2D& skeleton, const Frames& source,
                                                    const Frames& source_stylized);
// The blended difference of each target frame from its vote.
std::vector<PoseDifference> blend_voted_differences(const Vote& vote,
                                                    const std::vector<PoseDifference>& source_diffs);
// Applies per-frame differences to the target frames (apply_pose_difference per frame).
Frames apply_pose_differences(const Skeleton2D& skeleton, const Frames& target,
                              const std::vector<PoseDifference>& diffs, const ApplyOptions& options = {});

// ---- Foot contacts (beyond the paper) ----

// A leg chain: parents[knee] = hip, parents[ankle] = knee, parents[toe] = ankle.
struct Leg {
  int hip = -1, knee = -1, ankle = -1, toe = -1;
};

struct FootContactOptions {
  std::vector<Leg> legs;
  // A foot is planted while both its ankle and toe move less than max_speed * leg length per frame
  // (central difference) and its lower point is within max_height * leg length of the local ground:
  // under a foot point at x, the lowest ankle/toe point (largest y) of the whole sequence, of either
  // foot, within ground_radius * leg length horizontally (a ground profile from where the feet have
  // been; a slope or a step keeps its contacts). Leg length = mean thigh + shin.
  double max_speed = 0.03;
  double max_height = 0.1;
  double ground_radius = 0.5;
  int min_frames = 2;        // shorter planted runs are not contacts
  double max_stretch = 0.05;  // a leg may lengthen by this fraction (thigh and shin alike) to reach its pin
  int follow_frames = 3;     // frames after lift-off / before touch-down the foot moves as the target's does
  int blend_frames = 2;      // frames the pelvis shift of motion_style.plant_feet eases out over where no leg is posed
};

// One contact phase: frames [first, last] of leg `leg` (index into FootContactOptions::legs).
struct ContactPhase {
  int leg = 0, first = 0, last = 0;
};

// Contact phases of the target motion, ordered by leg, then frame.
std::vector<ContactPhase> detect_foot_contacts(const Skeleton2D& skeleton, const Frames& frames,
                                               const FootContactOptions& options);

// Keeps each foot of `stylized` planted over each phase: the ankle is pinned at its mean stylized
// position over the phase by two-bone IK (hip fixed, knee bending to the side it bends in the
// stylized pose, thigh and shin lengthened by up to max_stretch where the pin is out of reach), the
// toe points along the mean stylized foot; joints below the knee follow rigidly. Between phases the
// foot's path is built step by step: for follow_frames steps after lift-off (and before touch-down)
// each step is the target's own foot step (`target`, in the same frame as `stylized`) turned into
// the pinned foot's frame, so ankle and toe leave and land exactly at the target's speeds; then it
// blends (smoothstep) into the stylized foot's steps. What those steps miss of the landing pin is
// spread over the blended steps in proportion to w |step|, so no step is faster than the faster of
// the target's and the stylized foot's by more than that share (motion.cpp). With a pin on one side
// only (the motion's ends) the path hands over to the plain stylized one over 8 * follow_frames steps.
// Where each planted foot was put: per frame and leg, the ankle's goal and whether the leg was
// posed to reach it (inside a phase, or easing around one). A goal the leg could not reach even
// stretched is a shortfall for the caller to close (motion_style.plant_feet moves the pelvis).
struct FootGoals {
  Eigen::MatrixXd ankle;  // F x 2L: goal of leg l's ankle in columns 2l, 2l + 1
  Eigen::Matrix<bool, Eigen::Dynamic, Eigen::Dynamic> pinned;  // F x L
};
FootGoals keep_feet_planted(const Skeleton2D& skeleton, Frames& stylized, const Frames& target,
                            const std::vector<ContactPhase>& phases, const FootContactOptions& options);

// Per phase: the largest distance of the ankle or toe from its position at the phase's first frame.
Eigen::VectorXd foot_drift(const Frames& frames, const std::vector<ContactPhase>& phases,
                           const std::vector<Leg>& legs);

// ---- Everything together ----

struct StyleTransferOptions {
  SearchOptions search;
  VoteWeights vote_weights = VoteWeights::Uniform;
  ApplyOptions apply;
  bool foot_contacts = true;
  FootContactOptions feet;
  // Sub-skeleton matching: separate searches with the joint weights restricted to each set; a joint
  // in one set takes that match's blended difference, a joint in both (or neither) the circular
  // mean of the two, so the halves join smoothly at the shared joints (the spine).
  bool split_body = false;
  std::vector<int> upper_joints, lower_joints;
};

struct StyleTransferResult {
  Frames stylized;                    // stylized target, T x 2J
  SearchResult match, match_lower;    // match_lower/vote_lower only with split_body (else empty)
  Vote vote, vote_lower;
  std::vector<ContactPhase> contacts;  // detected on the target (empty with foot_contacts off)
};

// S_o = source, S_p = source_stylized (same skeleton), T_o = target.
StyleTransferResult transfer_motion_style(const Skeleton2D& source_skeleton, const Frames& source,
                                          const Frames& source_stylized, const Skeleton2D& target_skeleton,
                                          const Frames& target, const StyleTransferOptions& options = {},
                                          const Progress& progress = {});

}  // namespace toonsynth
