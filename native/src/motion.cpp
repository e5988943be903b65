#include "toonsynth/motion.hpp"

#include <omp.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>
#include <tuple>

namespace toonsynth {
namespace {

[[noreturn]] void invalid(const std::string& what, const std::string& msg) {
  throw std::invalid_argument(what + ": " + msg);
}

// Default (empty) -> ones; otherwise checks size, finiteness, >= 0 and a positive sum.
Eigen::VectorXd checked_weights(const Eigen::VectorXd& w, Eigen::Index n, const char* what) {
  if (w.size() == 0) return Eigen::VectorXd::Ones(n);
  if (w.size() != n) invalid(what, "expected " + std::to_string(n) + " weights, got " + std::to_string(w.size()));
  for (Eigen::Index i = 0; i < n; ++i)
    if (!std::isfinite(w[i]) || w[i] < 0) invalid(what, "weights must be finite and >= 0");
  if (!(w.sum() > 0)) invalid(what, "weights must not all be 0");
  return w;
}

int wrap_index(int i, int n) { return ((i % n) + n) % n; }

// Frames minus the mean position of all their joints and frames. D is invariant to translating
// either sequence, and centring keeps the expanded sums below well conditioned.
Frames centred(const Frames& frames) {
  const Eigen::Index J = frames.cols() / 2;
  double mean[2] = {0, 0};
  for (Eigen::Index f = 0; f < frames.rows(); ++f)
    for (Eigen::Index j = 0; j < J; ++j) {
      mean[0] += frames(f, 2 * j);
      mean[1] += frames(f, 2 * j + 1);
    }
  mean[0] /= static_cast<double>(J * frames.rows());
  mean[1] /= static_cast<double>(J * frames.rows());
  Frames c(frames.rows(), frames.cols());
  for (Eigen::Index f = 0; f < frames.rows(); ++f)
    for (Eigen::Index j = 0; j < J; ++j) {
      c(f, 2 * j) = frames(f, 2 * j) - mean[0];
      c(f, 2 * j + 1) = frames(f, 2 * j + 1) - mean[1];
    }
  return c;
}

// Per frame f: n(f) = sum_j w_j |x_fj|^2 and m(f) = sum_j w_j x_fj.
void frame_moments(const Frames& x, const Eigen::VectorXd& wj, Eigen::VectorXd& n, Eigen::MatrixX2d& m) {
  n.resize(x.rows());
  m.resize(x.rows(), 2);
  for (Eigen::Index f = 0; f < x.rows(); ++f) {
    double nf = 0, mx = 0, my = 0;
    for (Eigen::Index j = 0; j < wj.size(); ++j) {
      const double px = x(f, 2 * j), py = x(f, 2 * j + 1);
      nf += wj[j] * (px * px + py * py);
      mx += wj[j] * px;
      my += wj[j] * py;
    }
    n[f] = nf;
    m(f, 0) = mx;
    m(f, 1) = my;
  }
}

// Index of the first smallest entry. The minimum is found lane-wise first (vectorised), then its
// first occurrence; a plain compare-and-branch scan was a third of the search's own time.
int first_argmin(const Eigen::VectorXd& d) {
  constexpr int kLanes = 8;
  const int n = static_cast<int>(d.size());
  double lane[kLanes];
  std::fill(lane, lane + kLanes, std::numeric_limits<double>::infinity());
  int i = 0;
  for (; i + kLanes <= n; i += kLanes)
    for (int l = 0; l < kLanes; ++l) lane[l] = std::min(lane[l], d[i + l]);
  double m = *std::min_element(lane, lane + kLanes);
  for (; i < n; ++i) m = std::min(m, d[i]);
  for (i = 0; i < n; ++i)
    if (d[i] == m) return i;
  return 0;  // only if every entry is NaN, which finite input rules out
}

}  // namespace

// The distance expands, with d = T - S over the valid offsets and W = sum w_o w_j, into
//   D W = sum_o w_o [nT(k+o) + nS(i+o) - 2 G(k+o, i+o)] - |sum_o w_o (mT(k+o) - mS(i+o))|^2 / W,
// where G(f, g) = sum_j w_j T_fj . S_gj is a matrix product of the (weighted) frames. Away from the
// sequence ends the window sums of n and m are precomputed, so each (k, i) costs 2N+1 additions
// along a diagonal of G; target frames with a truncated window use the same terms offset by offset.
SearchResult search_windows(const Skeleton2D& source_skeleton, const Frames& source,
                            const Skeleton2D& target_skeleton, const Frames& target,
                            const SearchOptions& options, const Progress& progress) {
  check_same_topology(source_skeleton, "source", target_skeleton, "target");
  check_frames(source_skeleton, source, "source");
  check_frames(target_skeleton, target, "target");
  const int N = options.window_radius;
  if (N < 0) invalid("window_radius", "must be >= 0, got " + std::to_string(N));
  const int FS = static_cast<int>(source.rows()), FT = static_cast<int>(target.rows());
  if (2 * N + 1 > FS)
    invalid("window_radius", "N = " + std::to_string(N) + " needs a source of at least 2N+1 = " +
                                 std::to_string(2 * N + 1) + " frames, the source has " + std::to_string(FS));
  const int J = source_skeleton.joint_count();
  const Eigen::VectorXd wj = checked_weights(options.joint_weights, J, "joint_weights");
  const Eigen::VectorXd wo = checked_weights(options.window_weights, 2 * N + 1, "window_weights");
  const double sum_wj = wj.sum(), sum_wo = wo.sum();
  const bool cyclic = options.cyclic_source;

  const Frames T = centred(target), S = centred(source);
  Eigen::VectorXd nT, nS;
  Eigen::MatrixX2d mT, mS;
  frame_moments(T, wj, nT, mT);
  frame_moments(S, wj, nS, mS);

  // Weighted target frames, and source frames with a wrapped halo of N frames each side when cyclic,
  // so G's column halo + g holds source frame g for g in [-halo, FS + halo).
  Frames Tw = T;
  for (int j = 0; j < J; ++j) Tw.middleCols(2 * j, 2) *= wj[j];
  const int halo = cyclic ? N : 0;
  const int cols = FS + 2 * halo;
  // Column-major: Eigen computes the row-major G as (Sext Tw^T)^T and packs Sext as its left
  // operand for every block, which is a plain copy in this layout (a transposing one, 12% of
  // the search's time, in row-major).
  Eigen::MatrixXd Sext(cols, 2 * J);
  for (int g = -halo; g < FS + halo; ++g) Sext.row(g + halo) = S.row(wrap_index(g, FS));

  // Window sums over full windows: target frames k in [N, FT-N), source frames i in [N, FS-N)
  // (all i when cyclic).
  auto window_sums = [&](const Eigen::VectorXd& n, const Eigen::MatrixX2d& m, int F, bool wrap,
                         Eigen::VectorXd& nw, Eigen::MatrixX2d& mw) {
    nw = Eigen::VectorXd::Zero(F);
    mw = Eigen::MatrixX2d::Zero(F, 2);
    for (int k = 0; k < F; ++k) {
      if (!wrap && (k < N || k >= F - N)) continue;
      for (int o = -N; o <= N; ++o) {
        const int f = wrap ? wrap_index(k + o, F) : k + o;
        nw[k] += wo[o + N] * n[f];
        mw.row(k) += wo[o + N] * m.row(f);
      }
    }
  };
  Eigen::VectorXd NT, NS;
  Eigen::MatrixX2d MT, MS;
  window_sums(nT, mT, FT, false, NT, MT);
  window_sums(nS, mS, FS, cyclic, NS, MS);
  const int i_lo = cyclic ? 0 : N, i_hi = cyclic ? FS : FS - N;  // source frames with full windows
  const bool uniform_window = (wo.array() == wo[0]).all();
  // Prefix sums over source frames of n and m: window sums over any offsets in O(1), for the end
  // windows' challenge below.
  Eigen::VectorXd PnS = Eigen::VectorXd::Zero(FS + 1);
  Eigen::MatrixX2d PmS = Eigen::MatrixX2d::Zero(FS + 1, 2);
  for (int g = 0; g < FS; ++g) {
    PnS[g + 1] = PnS[g] + nS[g];
    PmS.row(g + 1) = PmS.row(g) + mS.row(g);
  }

  SearchResult result;
  result.best_source.resize(FT);
  result.distance.resize(FT);
  constexpr int kBlock = 64;
  const int blocks = (FT + kBlock - 1) / kBlock;
  std::atomic<int> blocks_done{0};

#pragma omp parallel
  {
    Frames G, Gdiag;  // Gdiag: G summed along its diagonals from the block's edge (made when needed)
    bool have_gdiag = false;
    Eigen::VectorXd C(FS + kBlock + 1), D(FS), Dend(FS);
#pragma omp for schedule(dynamic)
    for (int b = 0; b < blocks; ++b) {
      if (progress.cancelled()) continue;  // finish quickly; thrown below
      const int k0 = b * kBlock, k1 = std::min(FT, k0 + kBlock);
      const int r0 = std::max(0, k0 - N), r1 = std::min(FT, k1 + N);
      G.noalias() = Tw.middleRows(r0, r1 - r0) * Sext.transpose();
      have_gdiag = false;

      // D(k, i) over the offsets [o_lo, o_hi] (all inside both sequences, or wrapped), term by term.
      auto window_distance = [&](int k, int i, int o_lo, int o_hi) {
        double sw = 0, sa = 0, smx = 0, smy = 0;
        for (int o = o_lo; o <= o_hi; ++o) {
          const int f = k + o, g = i + o;
          const int gs = cyclic ? wrap_index(g, FS) : g;
          const double w = wo[o + N];
          sw += w;
          sa += w * (nT[f] + nS[gs] - 2 * G(f - r0, g + halo));
          smx += w * (mT(f, 0) - mS(gs, 0));
          smy += w * (mT(f, 1) - mS(gs, 1));
        }
        const double W = sw * sum_wj;
        if (!(W > 0)) return std::numeric_limits<double>::infinity();  // all these offsets weigh 0
        return (sa - (smx * smx + smy * smy) / W) / W;
      };
      // The target window's offsets, cut short at the target's ends.
      auto target_offsets = [&](int k) { return std::pair{std::max(-N, -k), std::min(N, FT - 1 - k)}; };
      // A source window that cannot cover the target window (i near the source's ends) is scored on
      // the offsets it has, against every covering window scored on the same offsets: it takes the
      // place of the best covering window `champion` only if it is closer than all of them there, by
      // the largest factor among such challengers (motion.hpp).
      auto challenge_at_the_ends = [&](int k, int champion, double champion_d) -> std::pair<int, double> {
        if (cyclic) return {champion, champion_d};
        const auto [t_lo, t_hi] = target_offsets(k);
        const int c_lo = -t_lo, c_hi = FS - t_hi;  // covering windows: i in [c_lo, c_hi)
        int winner = champion;
        double winner_d = champion_d, best_ratio = 1.0;
        auto challenge = [&](int i) {
          const int o_lo = std::max(t_lo, -i), o_hi = std::min(t_hi, FS - 1 - i);
          // Clamped: the expanded sums can round a little below 0.
          const double di = std::max(0.0, window_distance(k, i, o_lo, o_hi));
          double best_covering = std::max(0.0, window_distance(k, champion, o_lo, o_hi));
          if (!(di < best_ratio * best_covering)) return;  // cheap first test: the champion is as close
          if (uniform_window) {
            // Every covering window on [o_lo, o_hi] in O(1) each: sums along G's diagonals and over
            // the source's n and m by prefix sums (the same terms as window_distance).
            if (!have_gdiag) {
              Gdiag = G;
              for (Eigen::Index r = 1; r < Gdiag.rows(); ++r)
                for (Eigen::Index c = 1; c < Gdiag.cols(); ++c) Gdiag(r, c) += Gdiag(r - 1, c - 1);
              have_gdiag = true;
            }
            const double w = wo[0], W = w * (o_hi - o_lo + 1) * sum_wj;
            double nt = 0, mtx = 0, mty = 0;
            for (int o = o_lo; o <= o_hi; ++o) nt += nT[k + o], mtx += mT(k + o, 0), mty += mT(k + o, 1);
            const int r_hi = k + o_hi - r0, r_lo = k + o_lo - 1 - r0;  // r_lo >= -1
            // All covering windows at once, branch-free (vectorised), then their minimum lane-wise.
            const double* gh = Gdiag.row(r_hi).data() + o_hi;
            const double* gl = r_lo >= 0 ? Gdiag.row(r_lo).data() + o_lo - 1 : nullptr;
            const double *nh = PnS.data() + o_hi + 1, *nl = PnS.data() + o_lo;
            const double *xh = PmS.col(0).data() + o_hi + 1, *xl = PmS.col(0).data() + o_lo;
            const double *yh = PmS.col(1).data() + o_hi + 1, *yl = PmS.col(1).data() + o_lo;
            int c0 = c_lo;
            double* d = Dend.data();
            const double inv_W = 1.0 / W;
            auto one = [&](int c, double below) {
              const double sa = w * (nt + nh[c] - nl[c] - 2 * (gh[c] - below));
              const double dx = w * (mtx - xh[c] + xl[c]), dy = w * (mty - yh[c] + yl[c]);
              return (sa - (dx * dx + dy * dy) * inv_W) * inv_W;
            };
            if (r_lo < 0) {
              for (int c = c0; c < c_hi; ++c) d[c] = one(c, 0.0);
            } else {
              if (c0 + o_lo - 1 < 0) d[c0] = one(c0, 0.0), ++c0;  // its diagonal starts in column 0
              for (int c = c0; c < c_hi; ++c) {
                const double sa = w * (nt + nh[c] - nl[c] - 2 * (gh[c] - gl[c]));
                const double dx = w * (mtx - xh[c] + xl[c]), dy = w * (mty - yh[c] + yl[c]);
                d[c] = (sa - (dx * dx + dy * dy) * inv_W) * inv_W;
              }
            }
            constexpr int kLanes = 8;
            double lane[kLanes];
            std::fill(lane, lane + kLanes, best_covering);
            int c = c_lo;
            for (; c + kLanes <= c_hi; c += kLanes)
              for (int q = 0; q < kLanes; ++q) lane[q] = std::min(lane[q], d[c + q]);
            for (; c < c_hi; ++c) lane[0] = std::min(lane[0], d[c]);
            best_covering = std::max(0.0, *std::min_element(lane, lane + kLanes));
            if (!(di < best_ratio * best_covering)) return;  // a covering window is as close: no gain
          } else {
            for (int c = c_lo; c < c_hi; ++c) {
              best_covering = std::min(best_covering, std::max(0.0, window_distance(k, c, o_lo, o_hi)));
              if (!(di < best_ratio * best_covering)) return;  // a covering window is as close: no gain
            }
          }
          best_ratio = di / best_covering, winner = i, winner_d = di;
        };
        for (int i = 0; i < c_lo; ++i) challenge(i);                       // cut short at the start
        for (int i = std::max(c_lo, c_hi); i < FS; ++i) challenge(i);     // ... at the end
        return {winner, winner_d};
      };

      // C_k(i) = sum_o w_o G(k+o, i+o) for the full windows, stored along diagonals of G so that
      // C_k(i) and C_{k-1}(i-1) share a slot: with uniform w_o [paper], C_k(i) = C_{k-1}(i-1) +
      // w (G(k+N, i+N) - G(k-1-N, i-1-N)), two terms instead of 2N+1.
      bool have_previous = false;
      for (int k = k0; k < k1; ++k) {
        if (k >= N && k < FT - N) {
          double* c = C.data() + (k1 - k);
          if (uniform_window && have_previous) {
            const double w = wo[0];
            const double* plus = G.row(k + N - r0).data();
            const double* minus = G.row(k - 1 - N - r0).data();
            const int shift_plus = halo + N, shift_minus = halo - 1 - N;  // >= 0 from i = i_lo + 1 on
            for (int i = i_lo + 1; i < i_hi; ++i) c[i] += w * (plus[i + shift_plus] - minus[i + shift_minus]);
            c[i_lo] = 0;
            for (int o = -N; o <= N; ++o) c[i_lo] += wo[o + N] * G(k + o - r0, halo + i_lo + o);
          } else {
            std::fill(c + i_lo, c + i_hi, 0.0);
            for (int o = -N; o <= N; ++o) {
              const double w = wo[o + N];
              const double* g = G.row(k + o - r0).data();
              const int shift = halo + o;  // i + shift >= 0 for i >= i_lo
              for (int i = i_lo; i < i_hi; ++i) c[i] += w * g[i + shift];
            }
          }
          have_previous = true;
          const double inv_W = 1.0 / (sum_wo * sum_wj), ntk = NT[k], mxk = MT(k, 0), myk = MT(k, 1);
          const double* ns = NS.data();
          const double* mx = MS.col(0).data();
          const double* my = MS.col(1).data();
          double* d = D.data();
          for (int i = i_lo; i < i_hi; ++i) {
            const double dx = mxk - mx[i], dy = myk - my[i];
            d[i] = (ntk + ns[i] - 2 * c[i] - (dx * dx + dy * dy) * inv_W) * inv_W;
          }
          // Only covering (here: full) source windows are candidates; the ends challenge the best below.
          for (int i = 0; i < i_lo; ++i) D[i] = std::numeric_limits<double>::infinity();
          for (int i = i_hi; i < FS; ++i) D[i] = std::numeric_limits<double>::infinity();
        } else {
          have_previous = false;
          const auto [t_lo, t_hi] = target_offsets(k);
          for (int i = 0; i < FS; ++i)
            D[i] = cyclic || (i + t_lo >= 0 && i + t_hi < FS) ? window_distance(k, i, t_lo, t_hi)
                                                              : std::numeric_limits<double>::infinity();
        }
        const int champion = first_argmin(D);
        const auto [best, best_d] = challenge_at_the_ends(k, champion, D[champion]);
        result.best_source[k] = best;
        result.distance[k] = std::max(0.0, best_d);
      }
      const int done = ++blocks_done;
      if (omp_get_thread_num() == 0) progress.report(static_cast<double>(done) / blocks);
    }
  }
  progress.throw_if_cancelled();
  progress.report(1.0);
  return result;
}

Vote vote_windows(const Eigen::VectorXi& best_source, int source_frames, int window_radius, bool cyclic_source,
                  VoteWeights weights) {
  const int N = window_radius, FS = source_frames;
  const int FT = static_cast<int>(best_source.size());
  if (N < 0) invalid("window_radius", "must be >= 0, got " + std::to_string(N));
  if (FS < 1) invalid("source_frames", "must be >= 1, got " + std::to_string(FS));
  for (int k = 0; k < FT; ++k)
    if (best_source[k] < 0 || best_source[k] >= FS)
      invalid("best_source", "frame " + std::to_string(k) + " names source frame " + std::to_string(best_source[k]) +
                                 ", outside [0, " + std::to_string(FS) + ")");
  const int width = 2 * N + 1;
  Vote vote;
  vote.source.setConstant(FT, width, -1);
  vote.weight.setZero(FT, width);
  std::vector<std::pair<int, double>> entries;
  for (int k = 0; k < FT; ++k) {
    entries.clear();
    for (int kp = std::max(0, k - N); kp <= std::min(FT - 1, k + N); ++kp) {
      int i = best_source[kp] + (k - kp);
      if (cyclic_source) i = wrap_index(i, FS);
      if (i < 0 || i >= FS) continue;
      const double w = weights == VoteWeights::Taper ? (N + 1.0 - std::abs(k - kp)) / (N + 1.0) : 1.0;
      auto it = std::find_if(entries.begin(), entries.end(), [i](const auto& e) { return e.first == i; });
      if (it == entries.end()) entries.emplace_back(i, w);
      else it->second += w;
    }
    // k' = k always contributes i*(k), so entries is never empty.
    double total = 0;
    for (const auto& e : entries) total += e.second;
    std::sort(entries.begin(), entries.end(), [](const auto& a, const auto& b) {
      return a.second != b.second ? a.second > b.second : a.first < b.first;
    });
    for (size_t e = 0; e < entries.size(); ++e) {
      vote.source(k, e) = entries[e].first;
      vote.weight(k, e) = entries[e].second / total;
    }
  }
  return vote;
}

std::vector<PoseDifference> source_pose_differences(const Skeleton2D& skeleton, const Frames& source,
                                                    const Frames& source_stylized) {
  skeleton.validate("source_skeleton");
  check_frames(skeleton, source, "source");
  check_frames(skeleton, source_stylized, "source_stylized");
  if (source_stylized.rows() != source.rows())
    invalid("source_stylized", std::to_string(source_stylized.rows()) + " frames, source has " +
                                   std::to_string(source.rows()));
  std::vector<PoseDifference> diffs(source.rows());
  for (int i = 0; i < source.rows(); ++i)
    diffs[i] = pose_difference(skeleton, frame_positions(source_stylized, i), frame_positions(source, i));
  return diffs;
}

std::vector<PoseDifference> blend_voted_differences(const Vote& vote, const std::vector<PoseDifference>& source_diffs) {
  std::vector<PoseDifference> out(vote.source.rows());
  std::vector<const PoseDifference*> diffs;
  std::vector<double> weights;
  for (Eigen::Index k = 0; k < vote.source.rows(); ++k) {
    diffs.clear();
    weights.clear();
    for (Eigen::Index e = 0; e < vote.source.cols() && vote.source(k, e) >= 0; ++e) {
      if (vote.source(k, e) >= static_cast<int>(source_diffs.size()))
        invalid("vote", "names source frame " + std::to_string(vote.source(k, e)) + ", there are " +
                            std::to_string(source_diffs.size()));
      diffs.push_back(&source_diffs[vote.source(k, e)]);
      weights.push_back(vote.weight(k, e));
    }
    if (diffs.empty()) invalid("vote", "target frame " + std::to_string(k) + " has no source frames");
    out[k] = blend_pose_differences(diffs, weights);
  }
  return out;
}

Frames apply_pose_differences(const Skeleton2D& skeleton, const Frames& target,
                              const std::vector<PoseDifference>& diffs, const ApplyOptions& options) {
  if (static_cast<Eigen::Index>(diffs.size()) != target.rows())
    invalid("diffs", std::to_string(diffs.size()) + " differences for " + std::to_string(target.rows()) + " frames");
  Frames out(target.rows(), target.cols());
  for (int k = 0; k < target.rows(); ++k)
    set_frame_positions(out, k, apply_pose_difference(skeleton, frame_positions(target, k), diffs[k], options));
  return out;
}


// ---- Foot contacts ----

namespace {

Eigen::Vector2d joint_at(const Frames& x, int f, int j) { return {x(f, 2 * j), x(f, 2 * j + 1)}; }

void check_legs(const Skeleton2D& skeleton, const std::vector<Leg>& legs) {
  const int J = skeleton.joint_count();
  for (size_t l = 0; l < legs.size(); ++l) {
    const Leg& g = legs[l];
    const std::string name = "legs[" + std::to_string(l) + "]";
    for (int j : {g.hip, g.knee, g.ankle, g.toe})
      if (j < 0 || j >= J) invalid(name, "joint index " + std::to_string(j) + " outside [0, " + std::to_string(J) + ")");
    if (skeleton.parents[g.knee] != g.hip || skeleton.parents[g.ankle] != g.knee || skeleton.parents[g.toe] != g.ankle)
      invalid(name, "must be a chain hip -> knee -> ankle -> toe in the skeleton's parents");
  }
}

double cross(const Eigen::Vector2d& a, const Eigen::Vector2d& b) { return a.x() * b.y() - a.y() * b.x(); }

// Two-bone IK in the plane: the knee for hip h reaching `goal` with thigh a and shin b, bending to
// side `bend` (+1/-1: sign of cross(ankle - hip, knee - hip)). A goal beyond a + b lengthens both
// bones alike by up to the factor 1 + max_stretch; one still out of reach (or too near to fold to)
// leaves the leg pointing at it. Returns {knee, ankle}.
std::pair<Eigen::Vector2d, Eigen::Vector2d> two_bone_ik(const Eigen::Vector2d& h, const Eigen::Vector2d& goal,
                                                       double a, double b, double bend,
                                                       const Eigen::Vector2d& fallback_dir, double max_stretch) {
  Eigen::Vector2d to_goal = goal - h;
  double d = to_goal.norm();
  const Eigen::Vector2d u = d > 1e-12 ? Eigen::Vector2d(to_goal / d) : fallback_dir;
  if (d > a + b && a + b > 0) {
    const double k = std::min(d / (a + b), 1.0 + std::max(0.0, max_stretch));
    a *= k;
    b *= k;
  }
  d = std::clamp(d, std::abs(a - b), a + b);
  const double cos_hip = a > 0 && d > 0 ? std::clamp((a * a + d * d - b * b) / (2 * a * d), -1.0, 1.0) : 1.0;
  const double sin_hip = bend * std::sqrt(std::max(0.0, 1 - cos_hip * cos_hip));
  // Rotating u by +angle turns towards +cross (y down: clockwise on screen).
  const Eigen::Vector2d thigh_dir(u.x() * cos_hip - u.y() * sin_hip, u.x() * sin_hip + u.y() * cos_hip);
  return {h + a * thigh_dir, h + d * u};
}

double mean_leg_length(const Frames& frames, const Leg& g) {
  double sum = 0;
  for (int f = 0; f < frames.rows(); ++f)
    sum += (joint_at(frames, f, g.knee) - joint_at(frames, f, g.hip)).norm() +
           (joint_at(frames, f, g.ankle) - joint_at(frames, f, g.knee)).norm();
  return frames.rows() > 0 ? sum / static_cast<double>(frames.rows()) : 0.0;
}

double smoothstep(double v) {
  v = std::clamp(v, 0.0, 1.0);
  return v * v * (3 - 2 * v);
}

}  // namespace

std::vector<ContactPhase> detect_foot_contacts(const Skeleton2D& skeleton, const Frames& frames,
                                               const FootContactOptions& options) {
  skeleton.validate();
  check_frames(skeleton, frames, "frames");
  check_legs(skeleton, options.legs);
  const int F = static_cast<int>(frames.rows());
  std::vector<ContactPhase> phases;
  if (F < 2) return phases;
  const int L = static_cast<int>(options.legs.size());
  std::vector<double> leg_lengths(L);
  double mean_leg = 0;
  for (int l = 0; l < L; ++l) mean_leg += (leg_lengths[l] = mean_leg_length(frames, options.legs[l])) / L;
  // Local ground (motion.hpp): every ankle/toe point sorted by x; under each, the largest y within
  // the radius, by a sliding-window maximum (a deque of points with decreasing y).
  const double radius = options.ground_radius * mean_leg;
  struct Point { double x, y; int f, l, which; };
  std::vector<Point> points;
  for (int l = 0; l < L; ++l)
    for (int f = 0; f < F; ++f)
      for (int which = 0; which < 2; ++which) {
        const int j = which == 0 ? options.legs[l].ankle : options.legs[l].toe;
        points.push_back({frames(f, 2 * j), frames(f, 2 * j + 1), f, l, which});
      }
  std::sort(points.begin(), points.end(), [](const Point& a, const Point& b) {
    return std::tie(a.x, a.f, a.l, a.which) < std::tie(b.x, b.f, b.l, b.which);
  });
  // height[(l * F + f) * 2 + which]: how far that point is above the ground under it.
  std::vector<double> height(points.size());
  std::vector<size_t> window;  // indices into points, y decreasing
  size_t head = 0, next = 0;
  for (const Point& p : points) {
    while (next < points.size() && points[next].x <= p.x + radius) {
      while (window.size() > head && points[window.back()].y <= points[next].y) window.pop_back();
      window.push_back(next++);
      head = std::min(head, window.size() - 1);
    }
    while (points[window[head]].x < p.x - radius) ++head;
    height[(static_cast<size_t>(p.l) * F + p.f) * 2 + p.which] = points[window[head]].y - p.y;
  }
  for (int l = 0; l < L; ++l) {
    const Leg& g = options.legs[l];
    const double leg_length = leg_lengths[l];
    auto planted = [&](int f) {
      const int fa = std::max(0, f - 1), fb = std::min(F - 1, f + 1);
      const double dt = fb - fa;
      double speed = 0;
      for (int j : {g.ankle, g.toe})
        speed = std::max(speed, (joint_at(frames, fb, j) - joint_at(frames, fa, j)).norm() / dt);
      const size_t at = (static_cast<size_t>(l) * F + f) * 2;
      const double above = std::min(height[at], height[at + 1]);  // the foot's lower point
      return speed <= options.max_speed * leg_length && above <= options.max_height * leg_length;
    };
    for (int f = 0; f < F;) {
      if (!planted(f)) { ++f; continue; }
      int last = f;
      while (last + 1 < F && planted(last + 1)) ++last;
      if (last - f + 1 >= std::max(1, options.min_frames)) phases.push_back({static_cast<int>(l), f, last});
      f = last + 1;
    }
  }
  return phases;
}

FootGoals keep_feet_planted(const Skeleton2D& skeleton, Frames& stylized, const Frames& target,
                            const std::vector<ContactPhase>& phases, const FootContactOptions& options) {
  skeleton.validate();
  check_frames(skeleton, stylized, "stylized");
  check_frames(skeleton, target, "target");
  check_legs(skeleton, options.legs);
  const int F = static_cast<int>(stylized.rows());
  const int L = static_cast<int>(options.legs.size());
  if (target.rows() != F)
    invalid("target", std::to_string(target.rows()) + " frames, stylized has " + std::to_string(F));
  std::vector<std::vector<ContactPhase>> per_leg(L);
  for (const ContactPhase& p : phases) {
    if (p.leg < 0 || p.leg >= L || p.first < 0 || p.last >= F || p.first > p.last)
      invalid("phases", "contact phase (leg " + std::to_string(p.leg) + ", frames " + std::to_string(p.first) +
                            ".." + std::to_string(p.last) + ") does not fit " + std::to_string(L) + " legs and " +
                            std::to_string(F) + " frames");
    per_leg[p.leg].push_back(p);
  }
  // Per leg and frame: where ankle and toe should be (the stylized position where nothing pulls).
  std::vector<std::vector<Eigen::Vector2d>> goal(2 * L, std::vector<Eigen::Vector2d>(F));
  std::vector<std::vector<bool>> pinned(L, std::vector<bool>(F, false));
  for (int l = 0; l < L; ++l) {
    auto& mine = per_leg[l];
    std::sort(mine.begin(), mine.end(), [](const ContactPhase& a, const ContactPhase& b) { return a.first < b.first; });
    const Leg& g = options.legs[l];
    // Pins: each phase's mean stylized ankle, and the toe in the mean direction at the mean foot
    // length (the mean of a turning foot's two ends is shorter than the foot: a pinned foot of the
    // wrong length turns at another rate than the target's foot when it follows it).
    std::vector<Eigen::Vector2d> pin_ankle(mine.size(), Eigen::Vector2d::Zero()), pin_toe = pin_ankle;
    for (size_t q = 0; q < mine.size(); ++q) {
      double foot = 0;
      for (int f = mine[q].first; f <= mine[q].last; ++f) {
        const Eigen::Vector2d a = joint_at(stylized, f, g.ankle), t = joint_at(stylized, f, g.toe);
        pin_ankle[q] += a, pin_toe[q] += t, foot += (t - a).norm();
      }
      const double n = mine[q].last - mine[q].first + 1;
      pin_ankle[q] /= n;
      const Eigen::Vector2d dir = pin_toe[q] / n - pin_ankle[q];
      pin_toe[q] = pin_ankle[q] + (dir.norm() > 1e-12 ? Eigen::Vector2d(dir.normalized() * (foot / n)) : Eigen::Vector2d(dir));
    }
    std::vector<Eigen::Vector2d>& ankle_goal = goal[2 * l];
    std::vector<Eigen::Vector2d>& toe_goal = goal[2 * l + 1];
    for (int f = 0; f < F; ++f) ankle_goal[f] = joint_at(stylized, f, g.ankle), toe_goal[f] = joint_at(stylized, f, g.toe);
    // Each swing between phases (and before the first, after the last), motion.hpp. The goal path is
    // built from steps: step f-1 -> f moves by v = (1 - w) R v_T + w v_S, the target foot's own step
    // turned into the pinned foot's frame (R: pinned foot angle - the target foot's angle at the
    // nearer pin, which keeps speeds) blended with the stylized foot's step, w = 0 for the
    // follow_frames steps next to a pin. So |v| <= max(|v_T|, |v_S|). What these steps miss of the
    // landing pin, the catch-up D, is spread over the blended steps in proportion to w |v|: a step is
    // at most |D| / sum(w |v|) (the share by which the pins lengthen the swing) faster than |v|, a
    // follow step not at all. A swing with a pin on one side only hands over from the pin's path to
    // the stylized path (smoothstep over `open` steps), ending on it.
    const int K = std::max(0, options.follow_frames);
    const int open = std::max(2, 8 * K);
    auto foot_angle = [&](const Frames& x, int f) {
      const Eigen::Vector2d d = joint_at(x, f, g.toe) - joint_at(x, f, g.ankle);
      return std::atan2(d.y(), d.x());
    };
    // Rotation taking the target foot at frame `at` onto the pinned foot of phase q.
    auto turn_onto_pin = [&](size_t q, int at) {
      const Eigen::Vector2d d = pin_toe[q] - pin_ankle[q];
      const double angle = std::atan2(d.y(), d.x()) - foot_angle(target, at), c = std::cos(angle), sn = std::sin(angle);
      Eigen::Matrix2d r;
      r << c, -sn, sn, c;
      return r;
    };
    auto follow_weight = [&](int away) { return smoothstep(static_cast<double>(away - K) / std::max(1, K)); };
    auto set_goal = [&](int f, const Eigen::Vector2d& ankle, const Eigen::Vector2d& toe) {
      ankle_goal[f] = ankle, toe_goal[f] = toe, pinned[l][f] = true;
    };
    std::vector<Eigen::Vector2d> steps[2];
    std::vector<double> weight, share;
    for (size_t q = 0; q <= mine.size(); ++q) {
      const bool from_pin = q > 0, to_pin = q < mine.size();
      if (!from_pin && !to_pin) continue;
      if (from_pin && to_pin) {
        const int a = mine[q - 1].last, b = mine[q].first, n = b - a;  // steps a -> a+1, ..., b-1 -> b
        if (n < 2) continue;
        const Eigen::Matrix2d turn_lift = turn_onto_pin(q - 1, a), turn_land = turn_onto_pin(q, b);
        weight.resize(n);
        double sum_w = 0;
        for (int i = 0; i < n; ++i) sum_w += (weight[i] = follow_weight(std::min(i + 1, n - i)));
        Eigen::Vector2d x[2] = {pin_ankle[q - 1], pin_toe[q - 1]};
        const Eigen::Vector2d end[2] = {pin_ankle[q], pin_toe[q]};
        for (int which = 0; which < 2; ++which) {
          const int j = which == 0 ? g.ankle : g.toe;
          steps[which].resize(n);
          share.resize(n);
          Eigen::Vector2d reached = x[which];
          double sum_c = 0, sum_v = 0;
          for (int i = 0; i < n; ++i) {
            const int f = a + 1 + i;
            const Eigen::Vector2d own = (i + 1 <= n - i ? turn_lift : turn_land) * (joint_at(target, f, j) - joint_at(target, f - 1, j));
            const Eigen::Vector2d styled = joint_at(stylized, f, j) - joint_at(stylized, f - 1, j);
            steps[which][i] = (1 - weight[i]) * own + weight[i] * styled;
            reached += steps[which][i];
            sum_c += (share[i] = weight[i] * steps[which][i].norm());
            sum_v += steps[which][i].norm();
          }
          // A motionless foot spreads by w alone; a swing too short for a blended step (all within
          // follow_frames of a pin) by speed, then evenly.
          if (!(sum_c > 1e-9))
            for (int i = 0; i < n; ++i) share[i] = sum_w > 0 ? weight[i] : sum_v > 1e-9 ? steps[which][i].norm() : 1.0;
          double total = 0;
          for (double c : share) total += c;
          const Eigen::Vector2d catch_up = end[which] - reached;
          for (int i = 0; i < n; ++i) {
            x[which] += steps[which][i] + catch_up * (share[i] / total);
            steps[which][i] = x[which];  // now the goal at frame a + 1 + i
          }
        }
        for (int i = 0; i + 1 < n; ++i) set_goal(a + 1 + i, steps[0][i], steps[1][i]);
      } else {
        // One pin (frame p); frames p + dir * i, i = 1 .. open, as far as the motion goes.
        const int p = from_pin ? mine[q - 1].last : mine[q].first, dir = from_pin ? 1 : -1;
        const int n = from_pin ? std::min(open, F - 1 - p) : std::min(open, p);
        const Eigen::Matrix2d turn = turn_onto_pin(from_pin ? q - 1 : q, p);
        Eigen::Vector2d x[2] = {from_pin ? pin_ankle[q - 1] : pin_ankle[q], from_pin ? pin_toe[q - 1] : pin_toe[q]};
        for (int i = 1; i <= n; ++i) {
          const int f = p + dir * i, before = f - dir;
          const double w = follow_weight(i), h = smoothstep(static_cast<double>(i - K) / std::max(1, open - K));
          Eigen::Vector2d goal_at[2];
          for (int which = 0; which < 2; ++which) {
            const int j = which == 0 ? g.ankle : g.toe;
            x[which] += (1 - w) * turn * (joint_at(target, f, j) - joint_at(target, before, j)) +
                        w * (joint_at(stylized, f, j) - joint_at(stylized, before, j));
            goal_at[which] = (1 - h) * x[which] + h * joint_at(stylized, f, j);
          }
          set_goal(f, goal_at[0], goal_at[1]);
        }
      }
    }
    for (size_t q = 0; q < mine.size(); ++q)
      for (int f = mine[q].first; f <= mine[q].last; ++f)
        ankle_goal[f] = pin_ankle[q], toe_goal[f] = pin_toe[q], pinned[l][f] = true;
  }
  for (int f = 0; f < F; ++f) {
    const Points before = frame_positions(stylized, f);
    Points x = before;
    std::vector<bool> moved(skeleton.joint_count(), false);
    for (int l = 0; l < L; ++l) {
      if (!pinned[l][f]) continue;
      const Leg& g = options.legs[l];
      const Eigen::Vector2d h = x.row(g.hip), k = x.row(g.knee), a = x.row(g.ankle), t = x.row(g.toe);
      const double bend = cross(a - h, k - h) < 0 ? -1.0 : 1.0;
      const Eigen::Vector2d leg_dir = (a - h).norm() > 1e-12 ? Eigen::Vector2d((a - h).normalized()) : Eigen::Vector2d(0, 1);
      const auto [knee, ankle] = two_bone_ik(h, goal[2 * l][f], (k - h).norm(), (a - k).norm(), bend, leg_dir,
                                             options.max_stretch);
      const double foot = (t - a).norm();
      const Eigen::Vector2d toe_goal = goal[2 * l + 1][f] - ankle;
      const Eigen::Vector2d toe_dir = toe_goal.norm() > 1e-12 ? Eigen::Vector2d(toe_goal.normalized()) : Eigen::Vector2d(1, 0);
      x.row(g.knee) = knee;
      x.row(g.ankle) = ankle;
      x.row(g.toe) = ankle + foot * toe_dir;
      moved[g.knee] = moved[g.ankle] = moved[g.toe] = true;
    }
    // Points hanging off the moved chain joints keep their lengths and relative angles.
    const Pose2D old_pose = pose_from_positions(skeleton, before);
    Pose2D pose = pose_from_positions(skeleton, x);
    for (int j = 1; j < skeleton.joint_count(); ++j)
      if (!moved[j]) {
        pose.angle[j] = old_pose.angle[j];
        pose.length[j] = old_pose.length[j];
      }
    set_frame_positions(stylized, f, forward_kinematics(skeleton, pose));
  }
  FootGoals out;
  out.ankle.resize(F, 2 * L);
  out.pinned.resize(F, L);
  for (int l = 0; l < L; ++l)
    for (int f = 0; f < F; ++f) {
      out.ankle.row(f).segment<2>(2 * l) = goal[2 * l][f];
      out.pinned(f, l) = pinned[l][f];
    }
  return out;
}

Eigen::VectorXd foot_drift(const Frames& frames, const std::vector<ContactPhase>& phases, const std::vector<Leg>& legs) {
  Eigen::VectorXd drift = Eigen::VectorXd::Zero(static_cast<Eigen::Index>(phases.size()));
  for (size_t p = 0; p < phases.size(); ++p) {
    const ContactPhase& c = phases[p];
    if (c.leg < 0 || c.leg >= static_cast<int>(legs.size()) || c.first < 0 || c.last >= frames.rows())
      invalid("phases", "contact phase " + std::to_string(p) + " does not fit the legs and frames");
    for (int j : {legs[c.leg].ankle, legs[c.leg].toe}) {
      if (j < 0 || 2 * j + 1 >= frames.cols()) invalid("legs", "joint index " + std::to_string(j) + " out of range");
      for (int f = c.first; f <= c.last; ++f)
        drift[p] = std::max(drift[p], (joint_at(frames, f, j) - joint_at(frames, c.first, j)).norm());
    }
  }
  return drift;
}

// ---- Everything together ----

StyleTransferResult transfer_motion_style(const Skeleton2D& source_skeleton, const Frames& source,
                                          const Frames& source_stylized, const Skeleton2D& target_skeleton,
                                          const Frames& target, const StyleTransferOptions& options,
                                          const Progress& progress) {
  const std::vector<PoseDifference> source_diffs = source_pose_differences(source_skeleton, source, source_stylized);
  const int J = source_skeleton.joint_count(), FS = static_cast<int>(source.rows());
  const SearchOptions& so = options.search;
  StyleTransferResult r;
  std::vector<PoseDifference> diffs;
  if (!options.split_body) {
    r.match = search_windows(source_skeleton, source, target_skeleton, target, so, progress.sub(0, 0.9));
    r.vote = vote_windows(r.match.best_source, FS, so.window_radius, so.cyclic_source, options.vote_weights);
    diffs = blend_voted_differences(r.vote, source_diffs);
  } else {
    // Joint weights restricted to each half; share = 1 upper only, 0 lower only, 0.5 shared/neither.
    const Eigen::VectorXd wj = checked_weights(so.joint_weights, J, "joint_weights");
    Eigen::VectorXd in_upper = Eigen::VectorXd::Zero(J), in_lower = Eigen::VectorXd::Zero(J);
    for (auto [set, mask, name] : {std::tuple{&options.upper_joints, &in_upper, "upper_joints"},
                                   std::tuple{&options.lower_joints, &in_lower, "lower_joints"}}) {
      if (set->empty()) invalid(name, "split_body needs a non-empty joint set");
      for (int j : *set) {
        if (j < 0 || j >= J) invalid(name, "joint index " + std::to_string(j) + " outside [0, " + std::to_string(J) + ")");
        (*mask)[j] = 1;
      }
    }
    SearchOptions upper = so, lower = so;
    upper.joint_weights = (wj.array() * in_upper.array()).matrix();
    lower.joint_weights = (wj.array() * in_lower.array()).matrix();
    r.match = search_windows(source_skeleton, source, target_skeleton, target, upper, progress.sub(0, 0.45));
    r.match_lower = search_windows(source_skeleton, source, target_skeleton, target, lower, progress.sub(0.45, 0.9));
    r.vote = vote_windows(r.match.best_source, FS, so.window_radius, so.cyclic_source, options.vote_weights);
    r.vote_lower = vote_windows(r.match_lower.best_source, FS, so.window_radius, so.cyclic_source, options.vote_weights);
    const auto du = blend_voted_differences(r.vote, source_diffs), dl = blend_voted_differences(r.vote_lower, source_diffs);
    const Eigen::VectorXd share = (0.5 * (1.0 + in_upper.array() - in_lower.array())).matrix();
    diffs.resize(du.size());
    for (size_t k = 0; k < du.size(); ++k) diffs[k] = mix_pose_differences(du[k], dl[k], share);
  }
  progress.throw_if_cancelled();
  r.stylized = apply_pose_differences(target_skeleton, target, diffs, options.apply);
  if (options.foot_contacts) {
    r.contacts = detect_foot_contacts(target_skeleton, target, options.feet);
    keep_feet_planted(target_skeleton, r.stylized, target, r.contacts, options.feet);
  }
  progress.report(1.0);
  return r;
}

}  // namespace toonsynth

