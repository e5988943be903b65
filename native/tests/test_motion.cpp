#include <gtest/gtest.h>


#include <cmath>
#include <cstring>
#include <limits>
#include <random>

#include "procedural_motion.hpp"
#include "test_support.hpp"
#include "toonsynth/motion.hpp"

using namespace toonsynth;
using test::canonical_skeleton;
using test::gait_frames;
using test::Gait;

namespace {
constexpr double kPi = 3.14159265358979323846;

// The distance straight from its definition over target offsets [o_lo, o_hi]: explicit window
// centroids, no expansion; infinite where the source window lacks one of the offsets.
double reference_distance_on(const Frames& T, const Frames& S, int k, int i, int o_lo, int o_hi,
                             const SearchOptions& opt) {
  const int N = opt.window_radius, J = static_cast<int>(T.cols() / 2);
  const int FS = static_cast<int>(S.rows());
  std::vector<int> fs, gs;
  std::vector<double> ws;
  for (int o = o_lo; o <= o_hi; ++o) {
    int f = k + o, g = i + o;
    if (opt.cyclic_source) g = ((g % FS) + FS) % FS;
    if (g < 0 || g >= FS) return std::numeric_limits<double>::infinity();
    fs.push_back(f);
    gs.push_back(g);
    ws.push_back(opt.window_weights.size() ? opt.window_weights[o + N] : 1.0);
  }
  double W = 0, cT[2] = {0, 0}, cS[2] = {0, 0};
  for (size_t n = 0; n < fs.size(); ++n)
    for (int j = 0; j < J; ++j) {
      const double w = ws[n] * opt.joint_weights[j];
      W += w;
      for (int a = 0; a < 2; ++a) {
        cT[a] += w * T(fs[n], 2 * j + a);
        cS[a] += w * S(gs[n], 2 * j + a);
      }
    }
  for (int a = 0; a < 2; ++a) {
    cT[a] /= W;
    cS[a] /= W;
  }
  double D = 0;
  for (size_t n = 0; n < fs.size(); ++n)
    for (int j = 0; j < J; ++j)
      for (int a = 0; a < 2; ++a) {
        const double d = (T(fs[n], 2 * j + a) - cT[a]) - (S(gs[n], 2 * j + a) - cS[a]);
        D += ws[n] * opt.joint_weights[j] * d * d;
      }
  return D / W;
}

// The rule at the ends written out plainly (motion.hpp): the best source window covering the target
// window; a window cut short at the source's ends replaces it only if, on the offsets it has, it is
// closer than every covering window, by the largest factor. Returns {frame, distance}.
std::pair<int, double> reference_match(const Frames& T, const Frames& S, int k, const SearchOptions& opt) {
  const int N = opt.window_radius, FT = static_cast<int>(T.rows()), FS = static_cast<int>(S.rows());
  const int t_lo = std::max(-N, -k), t_hi = std::min(N, FT - 1 - k);
  int best = 0;
  double best_d = std::numeric_limits<double>::infinity();
  for (int i = 0; i < FS; ++i) {
    const double d = reference_distance_on(T, S, k, i, t_lo, t_hi, opt);
    if (d < best_d) best_d = d, best = i;
  }
  if (opt.cyclic_source) return {best, best_d};
  int winner = best;
  double winner_d = best_d, best_ratio = 1;
  for (int i = 0; i < FS; ++i) {
    if (std::isfinite(reference_distance_on(T, S, k, i, t_lo, t_hi, opt))) continue;  // covering
    const int o_lo = std::max(t_lo, -i), o_hi = std::min(t_hi, FS - 1 - i);
    const double di = reference_distance_on(T, S, k, i, o_lo, o_hi, opt);
    double covering = std::numeric_limits<double>::infinity();
    for (int c = 0; c < FS; ++c)
      if (std::isfinite(reference_distance_on(T, S, k, c, t_lo, t_hi, opt)))
        covering = std::min(covering, reference_distance_on(T, S, k, c, o_lo, o_hi, opt));
    if (di < best_ratio * covering) best_ratio = di / covering, winner = i, winner_d = di;
  }
  return {winner, winner_d};
}

Frames random_frames(std::mt19937& rng, int F, int J, double spread) {
  std::normal_distribution<double> n(0, spread);
  Frames x(F, 2 * J);
  for (int f = 0; f < F; ++f)
    for (int c = 0; c < 2 * J; ++c) x(f, c) = 300 + n(rng);
  return x;
}

Skeleton2D star(int J) {
  Skeleton2D s;
  for (int j = 0; j < J; ++j) {
    s.names.push_back("j" + std::to_string(j));
    s.parents.push_back(j == 0 ? -1 : 0);
  }
  return s;
}

// A source walk whose arm swing grows over time, so no two windows are alike (no ties).
Gait ramped_walk(int frames, double ramp = 0.6) {
  Gait g;
  g.ramp = ramp;
  g.ramp_frames = frames;
  return g;
}

// An exaggerated stylization of `source`: legs and arms swing further, the body bounces.
Frames stylize_procedurally(const Skeleton2D& s, const Frames& source, double legs, double arms) {
  Frames out(source.rows(), source.cols());
  for (int f = 0; f < source.rows(); ++f) {
    Pose2D p = pose_from_positions(s, frame_positions(source, f));
    const double ph = 2 * kPi * f / 32.0;
    p.root.y() += 6 * std::sin(2 * ph);
    for (int j : {10, 14}) p.angle[j] += legs * std::sin(ph + (j == 14 ? kPi : 0));
    for (int j : {11, 15}) p.angle[j] += 0.6 * legs * std::cos(ph + (j == 15 ? kPi : 0));
    for (int j : {5, 8}) p.angle[j] += arms * std::sin(ph + (j == 8 ? kPi : 0));
    p.length[1] *= 1.1;
    set_frame_positions(out, f, forward_kinematics(s, p));
  }
  return out;
}

FootContactOptions canonical_feet() {
  FootContactOptions o;
  o.legs = {{10, 11, 12, 13}, {14, 15, 16, 17}};
  return o;
}
}  // namespace

void expect_search_equals_brute_force(std::mt19937& rng, bool cyclic, int N, bool uniform_window) {
  const int J = 5;
  const Skeleton2D s = star(J);
  // 150 target frames: several blocks of the blocked search.
  const Frames T = random_frames(rng, 150, J, 20), S = random_frames(rng, 23, J, 20);
  SearchOptions opt;
  opt.window_radius = N;
  opt.cyclic_source = cyclic;
  std::uniform_real_distribution<double> u(0.2, 2);
  opt.joint_weights.resize(J);
  for (int j = 0; j < J; ++j) opt.joint_weights[j] = u(rng);
  // Uniform window weights take the running-sum path, others the full window sum.
  opt.window_weights = Eigen::VectorXd::Constant(2 * N + 1, 0.7);
  if (!uniform_window)
    for (int o = 0; o <= 2 * N; ++o) opt.window_weights[o] = u(rng);
  const SearchResult r = search_windows(s, S, s, T, opt);
  for (int k = 0; k < T.rows(); ++k) {
    const auto [best, best_d] = reference_match(T, S, k, opt);
    // Ties aside: a different frame is only acceptable at the same distance.
    if (r.best_source[k] != best) {
      EXPECT_NEAR(r.distance[k], best_d, 1e-9 * best_d) << "k=" << k;
    }
    EXPECT_NEAR(r.distance[k], best_d, 1e-8 * best_d + 1e-9)
        << "cyclic=" << cyclic << " N=" << N << " uniform=" << uniform_window << " k=" << k;
  }
}

TEST(Motion, SearchEqualsBruteForceOnRandomData) {
  std::mt19937 rng(11);
  for (bool cyclic : {false, true})
    for (int N : {0, 2, 4})
      for (bool uniform : {false, true}) expect_search_equals_brute_force(rng, cyclic, N, uniform);
}

TEST(Motion, EndWindowsWinAtTheirShare) {
  // Independent random frames: every source frame is equally likely to be the best, so windows cut
  // short at the source's ends (2N of FS) should win about 2N / FS of the full target windows. Scoring
  // them on fewer terms (normalised) made them win far more often; barring them, never.
  std::mt19937 rng(19);
  const Skeleton2D s = star(5);
  const int N = 4, FS = 40, FT = 400, sources = 20;
  int at_end = 0, total = 0;
  for (int rep = 0; rep < sources; ++rep) {
    const Frames S = random_frames(rng, FS, 5, 20), T = random_frames(rng, FT, 5, 20);
    const SearchResult r = search_windows(s, S, s, T);
    for (int k = N; k < FT - N; ++k, ++total) at_end += r.best_source[k] < N || r.best_source[k] >= FS - N;
  }
  const double share = 2.0 * N / FS, rate = static_cast<double>(at_end) / total;  // measured 0.21 for 0.20
  EXPECT_NEAR(rate, share, 0.05);
}

TEST(Motion, AnEndWindowThatMatchesIsFound) {
  // A full target window whose frames are source frames 0..N+1 around source frame 1 (the rest of the
  // window noise): it matches source frame 1 exactly on the offsets that frame's window has.
  std::mt19937 rng(23);
  const Skeleton2D s = star(4);
  const int N = 4, FS = 30, FT = 40, k = 20;
  const Frames S = random_frames(rng, FS, 4, 25);
  Frames T = random_frames(rng, FT, 4, 25);
  for (int o = -1; o <= N; ++o) T.row(k + o) = S.row(1 + o);
  const SearchResult r = search_windows(s, S, s, T);
  EXPECT_EQ(r.best_source[k], 1);
  EXPECT_NEAR(r.distance[k], 0.0, 1e-9);
  // The same window at the source's other end.
  Frames T2 = random_frames(rng, FT, 4, 25);
  for (int o = -N; o <= 2; ++o) T2.row(k + o) = S.row(FS - 3 + o);
  EXPECT_EQ(search_windows(s, S, s, T2).best_source[k], FS - 3);
}

TEST(Motion, SearchIsIdenticalOnOneAndTwoThreads) {
  std::mt19937 rng(5);
  const Skeleton2D s = star(7);
  const Frames T = random_frames(rng, 300, 7, 30), S = random_frames(rng, 80, 7, 30);
  const SearchResult one = toonsynth::testing::on_threads(1, [&] { return search_windows(s, S, s, T); });
  const SearchResult two = toonsynth::testing::on_threads(2, [&] { return search_windows(s, S, s, T); });
  EXPECT_EQ(one.best_source, two.best_source);
  EXPECT_EQ(0, std::memcmp(one.distance.data(), two.distance.data(), sizeof(double) * one.distance.size()));
}

TEST(Motion, IdentityMatchesEveryFrameToItselfAndReproducesTheStylizedSource) {
  const Skeleton2D s = canonical_skeleton();
  const int F = 120;
  Frames source = gait_frames(ramped_walk(F), F);
  std::mt19937 rng(2);
  std::normal_distribution<double> noise(0, 0.5);
  for (int f = 0; f < F; ++f)
    for (int c = 0; c < source.cols(); ++c) source(f, c) += noise(rng);
  const Frames stylized = stylize_procedurally(s, source, 0.3, 0.4);
  StyleTransferOptions opt;
  opt.foot_contacts = false;
  const StyleTransferResult r = transfer_motion_style(s, source, stylized, s, source, opt);
  for (int k = 0; k < F; ++k) {
    ASSERT_EQ(r.match.best_source[k], k);
    ASSERT_EQ(r.vote.source(k, 0), k);
    ASSERT_EQ(r.vote.weight(k, 0), 1.0);
    ASSERT_EQ(r.vote.source(k, 1), -1);
  }
  EXPECT_LT((r.stylized - stylized).cwiseAbs().maxCoeff(), 1e-9);
}

TEST(Motion, SlowedDownCopyMapsMonotonically) {
  const Skeleton2D s = canonical_skeleton();
  const int F = 128;
  // Windows told apart by the lean, not by limb speed (which the slowed copy does not share).
  Gait g;
  g.lean_ramp = 0.6;
  g.ramp_frames = F;
  const Frames source = gait_frames(g, F), slow = gait_frames(g, 2 * F - 1, 0, 0.5);
  const SearchResult r = search_windows(s, source, s, slow);
  // Where the right source frame k/2 has a full window: near the source's ends a full target window
  // has no full source window to meet there (only truncated ones, which it is not compared with).
  const int N = SearchOptions{}.window_radius, lo = 2 * N, hi = 2 * (F - N) - 1;
  int worst = 0;
  for (int k = lo + 1; k < hi; ++k) EXPECT_GE(r.best_source[k], r.best_source[k - 1]) << "k=" << k;
  for (int k = lo; k < hi; ++k) worst = std::max(worst, std::abs(2 * r.best_source[k] - k));
  EXPECT_LE(worst, 4) << "target frame k should map near source frame k/2";
}

TEST(Motion, ReversedRunMatchesAWalkWorseThanAWalk) {
  const Skeleton2D s = canonical_skeleton();
  const Frames source = gait_frames(Gait{}, 96);
  Gait other_walk;
  other_walk.period = 30;
  other_walk.speed = 4.4;
  other_walk.arm_swing = 0.45;
  const Frames walk = gait_frames(other_walk, 80, 7);
  const Frames run = gait_frames(test::run_gait(), 80);
  const Frames reversed_run = run.colwise().reverse();
  const double walk_d = search_windows(s, source, s, walk).distance.mean();
  const double run_d = search_windows(s, source, s, reversed_run).distance.mean();
  std::cout << "mean best distance: walk " << walk_d << " px^2, reversed run " << run_d << " px^2\n";
  EXPECT_LT(walk_d * 3, run_d);
}

TEST(Motion, CyclicSourceWrapsAcrossTheLoop) {
  // A one-cycle loop; the target straddles the loop point. Non-cyclic search has truncated windows
  // there, cyclic search finds the exact frames.
  const Skeleton2D s = canonical_skeleton();
  Gait g;
  g.speed = 0;  // in place, so the loop closes exactly
  const Frames loop = gait_frames(g, 32);
  const Frames target = gait_frames(g, 20, 22);
  SearchOptions opt;
  opt.cyclic_source = true;
  const SearchResult r = search_windows(s, loop, s, target, opt);
  for (int k = 0; k < target.rows(); ++k) {
    EXPECT_EQ(r.best_source[k], (22 + k) % 32) << "k=" << k;
    EXPECT_LT(r.distance[k], 1e-6);
  }
  const Vote v = vote_windows(r.best_source, 32, 4, true);
  EXPECT_EQ(v.source(10, 0), 0);  // 22 + 10 wraps to source frame 0
}

TEST(Motion, VoteGathersShiftedNeighboursAndNormalises) {
  // i* = 10, 10, 20, 12, 13 with N = 1: frame 2 gets 10+1 (from k'=1), 20 (k'=2), 12-1 (k'=3).
  Eigen::VectorXi best(5);
  best << 10, 10, 20, 12, 13;
  const Vote v = vote_windows(best, 30, 1);
  EXPECT_EQ(v.source(2, 0), 11);
  EXPECT_NEAR(v.weight(2, 0), 2.0 / 3, 1e-15);
  EXPECT_EQ(v.source(2, 1), 20);
  EXPECT_NEAR(v.weight(2, 1), 1.0 / 3, 1e-15);
  EXPECT_EQ(v.source(2, 2), -1);
  EXPECT_EQ(v.weight(2, 2), 0);
  // First frame: only k' in {0, 1}: 10 and 10-1.
  EXPECT_NEAR(v.weight(0, 0) + v.weight(0, 1), 1, 1e-15);
  // Taper: the window centred on k counts double with N = 1.
  const Vote t = vote_windows(best, 30, 1, false, VoteWeights::Taper);
  EXPECT_EQ(t.source(2, 0), 11);
  EXPECT_NEAR(t.weight(2, 0), 0.5, 1e-15);
  EXPECT_NEAR(t.weight(2, 1), 0.5, 1e-15);
  // Candidates before the first source frame are dropped for a non-cyclic source.
  best << 0, 0, 0, 0, 0;
  const Vote e = vote_windows(best, 30, 1);
  EXPECT_EQ(e.source(0, 0), 0);  // k' = 1 would vote for source frame -1
  EXPECT_EQ(e.weight(0, 0), 1);
  EXPECT_EQ(e.source(0, 1), -1);
  EXPECT_EQ(e.source(1, 0), 0);  // {0 (k'=1), 1 (k'=0)}; k'=2 votes -1
  EXPECT_EQ(e.source(1, 1), 1);
  EXPECT_NEAR(e.weight(1, 0), 0.5, 1e-15);
}

TEST(Motion, FootContactsKeepStylizedFeetPlanted) {
  const Skeleton2D s = canonical_skeleton();
  const Frames source = gait_frames(Gait{}, 96);
  const Frames stylized = stylize_procedurally(s, source, 0.35, 0.3);
  Gait tg;
  tg.period = 30;
  tg.speed = 4.2;
  const Frames target = gait_frames(tg, 150, 3);
  StyleTransferOptions opt;
  opt.feet = canonical_feet();
  const StyleTransferResult on = transfer_motion_style(s, source, stylized, s, target, opt);
  opt.foot_contacts = false;
  const StyleTransferResult off = transfer_motion_style(s, source, stylized, s, target, opt);

  const std::vector<ContactPhase> phases = detect_foot_contacts(s, target, opt.feet);
  ASSERT_GE(phases.size(), 8u);  // 5 cycles, two feet
  EXPECT_EQ(on.contacts.size(), phases.size());
  for (const ContactPhase& p : phases)  // stance = 0.6 * 30 frames, shorter only at the sequence ends
    if (p.first > 0 && p.last < target.rows() - 1) EXPECT_GE(p.last - p.first + 1, 17);
  const Eigen::VectorXd target_drift = foot_drift(target, phases, opt.feet.legs);
  const Eigen::VectorXd drift_on = foot_drift(on.stylized, phases, opt.feet.legs);
  const Eigen::VectorXd drift_off = foot_drift(off.stylized, phases, opt.feet.legs);
  std::cout << "planted-foot drift per contact phase (px), target / stylized with contacts on / off:\n";
  for (Eigen::Index p = 0; p < drift_on.size(); ++p)
    std::cout << "  phase " << p << " (leg " << phases[p].leg << ", frames " << phases[p].first << ".."
              << phases[p].last << "): " << target_drift[p] << " / " << drift_on[p] << " / " << drift_off[p] << "\n";
  EXPECT_LT(drift_on.maxCoeff(), 1.0);
  EXPECT_GT(drift_off.maxCoeff(), 10.0);  // the stylization really does slide the feet
  // The IK keeps each knee bending to the side it bends without contacts.
  for (int f = 0; f < target.rows(); ++f)
    for (const Leg& g : opt.feet.legs) {
      auto side = [&](const Frames& x) {
        const Eigen::Vector2d h = x.row(f).segment<2>(2 * g.hip), k = x.row(f).segment<2>(2 * g.knee),
                              a = x.row(f).segment<2>(2 * g.ankle);
        return (a - h).x() * (k - h).y() - (a - h).y() * (k - h).x() > 0;
      };
      EXPECT_EQ(side(on.stylized), side(off.stylized)) << "frame " << f;
    }
  // Contacts change only the legs: the rest of the stylized pose stays as applied.
  for (int j : {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 14})
    EXPECT_LT((on.stylized.middleCols(2 * j, 2) - off.stylized.middleCols(2 * j, 2)).cwiseAbs().maxCoeff(), 1e-9);
}

TEST(Motion, ContactsAreFoundAboveTheLocalGround) {
  // The same walk on flat ground and up a slope (every point raised by 0.25 px per px of x; 150 frames
  // climb 150 px, more than the 0.1 leg lengths = 20 px that a contact may be off the ground): above
  // the local ground the slope has the flat walk's contacts; above one ground line for the sequence
  // (a radius covering the whole walk) the uphill ones are lost.
  const Skeleton2D s = canonical_skeleton();
  const Frames flat = gait_frames(Gait{}, 150);
  Frames slope = flat;
  for (int f = 0; f < slope.rows(); ++f)
    for (int j = 0; j < s.joint_count(); ++j) slope(f, 2 * j + 1) -= 0.25 * (slope(f, 2 * j) - flat(0, 0));
  FootContactOptions o = canonical_feet();
  const auto on_flat = detect_foot_contacts(s, flat, o), on_slope = detect_foot_contacts(s, slope, o);
  ASSERT_GE(on_flat.size(), 8u);
  ASSERT_EQ(on_slope.size(), on_flat.size());
  for (size_t p = 0; p < on_flat.size(); ++p) {
    EXPECT_EQ(on_slope[p].leg, on_flat[p].leg);
    EXPECT_NEAR(on_slope[p].first, on_flat[p].first, 1);
    EXPECT_NEAR(on_slope[p].last, on_flat[p].last, 1);
  }
  o.ground_radius = 1e6;
  EXPECT_LT(detect_foot_contacts(s, slope, o).size(), on_flat.size() / 2);
}

TEST(Motion, AnOutOfReachPinStretchesTheLegByAtMostMaxStretch) {
  // A standing frame and the same pose raised by dy, planted over both frames: the pin is the mean
  // ankle, dy / 2 below the raised frame's ankle. Raised so far that the pin lies 3 % beyond the leg
  // (thigh + shin), the leg stretches to reach it; 20 % beyond, it stretches by exactly 5 % towards
  // it. Oracle: the geometry of pin and hip.
  const Skeleton2D s = canonical_skeleton();
  const Leg g{10, 11, 12, 13};
  auto at = [](const Frames& m, int f, int j) { return Eigen::Vector2d(m(f, 2 * j), m(f, 2 * j + 1)); };
  const Frames stand = gait_frames(Gait{}, 1);
  const double leg = (at(stand, 0, g.knee) - at(stand, 0, g.hip)).norm() +
                     (at(stand, 0, g.ankle) - at(stand, 0, g.knee)).norm();
  FootContactOptions o;
  o.legs = {g};
  for (double beyond : {1.03, 1.20}) {
    // dy such that |pin - hip| = beyond * leg on the raised frame (pin = ankle + dy / 2 down there).
    const Eigen::Vector2d d = at(stand, 0, g.ankle) - at(stand, 0, g.hip);  // hip -> ankle, standing
    double lo = 0, hi = 4 * leg;
    for (int it = 0; it < 200; ++it) {
      const double mid = 0.5 * (lo + hi);
      ((d + Eigen::Vector2d(0, mid / 2)).norm() < beyond * leg ? lo : hi) = mid;
    }
    const double dy = lo;
    Frames x(2, stand.cols());
    x.row(0) = stand.row(0);
    x.row(1) = stand.row(0);
    for (int j = 0; j < s.joint_count(); ++j) x(1, 2 * j + 1) -= dy;
    const Eigen::Vector2d pin = 0.5 * (at(x, 0, g.ankle) + at(x, 1, g.ankle)), hip = at(x, 1, g.hip);
    ASSERT_NEAR((pin - hip).norm(), beyond * leg, 1e-6);
    Frames planted = x;
    keep_feet_planted(s, planted, x, {{0, 0, 1}}, o);
    const Eigen::Vector2d ankle = at(planted, 1, g.ankle);
    if (beyond < 1 + o.max_stretch) {
      EXPECT_LT((ankle - pin).norm(), 1e-9) << beyond;
    } else {
      EXPECT_NEAR((ankle - hip).norm(), (1 + o.max_stretch) * leg, 1e-9) << beyond;
      EXPECT_LT(((ankle - hip).normalized() - (pin - hip).normalized()).norm(), 1e-9);  // pointing at it
    }
    EXPECT_LT((at(planted, 0, g.ankle) - pin).norm(), 1e-9);  // the standing frame reaches it bent
  }
}

TEST(Motion, SplitBodyMatchesUpperAndLowerBodySeparately) {
  // Target frame k: legs (and pelvis) of source frame k+10, upper body of source frame k+40.
  const Skeleton2D s = canonical_skeleton();
  const int F = 160;
  const Frames source = gait_frames(ramped_walk(F), F);
  const int T = 100;
  Frames target(T, 36);
  for (int k = 0; k < T; ++k) {
    Points lower = frame_positions(source, k + 10), upper = frame_positions(source, k + 40);
    for (int j = 1; j <= 9; ++j) lower.row(j) = upper.row(j) - upper.row(0) + lower.row(0);
    set_frame_positions(target, k, lower);
  }
  const Frames stylized = stylize_procedurally(s, source, 0.3, 0.5);
  StyleTransferOptions opt;
  opt.foot_contacts = false;
  opt.split_body = true;
  opt.upper_joints = {0, 1, 2, 3, 4, 5, 6, 7, 8, 9};
  opt.lower_joints = {0, 1, 10, 11, 12, 13, 14, 15, 16, 17};
  const StyleTransferResult r = transfer_motion_style(s, source, stylized, s, target, opt);
  int upper_hits = 0;
  for (int k = 0; k < T; ++k) {
    EXPECT_EQ(r.match_lower.best_source[k], k + 10) << "k=" << k;
    upper_hits += std::abs(r.match.best_source[k] - (k + 40)) <= 1;
  }
  EXPECT_GE(upper_hits, 90);
  // Knee angles follow the lower-body match exactly: source frame k+10's difference.
  for (int k = 5; k < T - 5; ++k) {
    const Pose2D out = pose_from_positions(s, frame_positions(r.stylized, k));
    const Pose2D in = pose_from_positions(s, frame_positions(target, k));
    const PoseDifference d = pose_difference(s, frame_positions(stylized, k + 10), frame_positions(source, k + 10));
    EXPECT_NEAR(wrap_angle(out.angle[11] - in.angle[11] - d.d_angle[11]), 0, 1e-9);
  }
}

TEST(Motion, BadInputIsAClearErrorNotACrash) {
  const Skeleton2D s = canonical_skeleton();
  const Frames source = gait_frames(Gait{}, 20);
  auto message = [](auto&& call) { return toonsynth::testing::error_message(call); };
  auto has = [](const std::string& m, const char* part) { return m.find(part) != std::string::npos; };
  Skeleton2D fewer = s;
  fewer.parents.pop_back();
  fewer.names.pop_back();
  const Frames fewer_frames = source.leftCols(34);
  EXPECT_TRUE(has(message([&] { search_windows(s, source, fewer, fewer_frames); }), "17 joints")) ;
  Skeleton2D rewired = s;
  rewired.parents[13] = 11;
  EXPECT_TRUE(has(message([&] { search_windows(s, source, rewired, source); }), "topology"));
  Frames nan_frames = source;
  nan_frames(3, 11) = std::nan("");
  const std::string nan_msg = message([&] { search_windows(s, source, s, nan_frames); });
  EXPECT_TRUE(has(nan_msg, "target") && has(nan_msg, "frame 3") && has(nan_msg, "not finite")) << nan_msg;
  SearchOptions big;
  big.window_radius = 10;
  const std::string n_msg = message([&] { search_windows(s, source, s, source, big); });
  EXPECT_TRUE(has(n_msg, "window_radius") && has(n_msg, "21 frames")) << n_msg;
  big.window_radius = -1;
  EXPECT_TRUE(has(message([&] { search_windows(s, source, s, source, big); }), "window_radius"));
  SearchOptions w;
  w.joint_weights = Eigen::VectorXd::Zero(18);
  EXPECT_TRUE(has(message([&] { search_windows(s, source, s, source, w); }), "joint_weights"));
  Eigen::VectorXi best(3);
  best << 0, 25, 1;
  EXPECT_TRUE(has(message([&] { vote_windows(best, 20, 4); }), "best_source"));
  FootContactOptions legs;
  legs.legs = {{10, 12, 11, 13}};
  EXPECT_TRUE(has(message([&] { detect_foot_contacts(s, source, legs); }), "legs[0]"));
  EXPECT_TRUE(has(message([&] { transfer_motion_style(s, source, source.topRows(5), s, source); }),
                  "source_stylized"));
}

TEST(Motion, AFootLeavesAndLandsAtTheTargetsSpeed) {
  // Stylized = the target's legs swung 4 degrees further forward about the hips (a reachable pose,
  // same bone lengths): for follow_frames steps after lift-off and before touch-down every ankle and
  // toe step is exactly as long as the target's own (oracle: the target's frames); between two
  // contacts no step is more than 15 % longer than the longer of the target's and the stylized step.
  const Skeleton2D s = canonical_skeleton();
  Gait tg;
  tg.period = 30;
  tg.speed = 4.2;
  const Frames target = gait_frames(tg, 150, 3);
  FootContactOptions feet = canonical_feet();
  Frames stylized = target;
  const double c = std::cos(0.07), sn = std::sin(0.07);
  for (int f = 0; f < target.rows(); ++f)
    for (const Leg& g : feet.legs) {
      const Eigen::Vector2d h = target.row(f).segment<2>(2 * g.hip);
      for (int j : {g.knee, g.ankle, g.toe}) {
        const Eigen::Vector2d v = target.row(f).segment<2>(2 * j).transpose() - h;
        stylized.row(f).segment<2>(2 * j) = h + Eigen::Vector2d(c * v.x() - sn * v.y(), sn * v.x() + c * v.y());
      }
    }
  const std::vector<ContactPhase> phases = detect_foot_contacts(s, target, feet);
  ASSERT_GE(phases.size(), 8u);
  Frames planted = stylized;
  keep_feet_planted(s, planted, target, phases, feet);
  auto step = [](const Frames& x, int f, int j) {
    return (x.row(f).segment<2>(2 * j) - x.row(f - 1).segment<2>(2 * j)).norm();
  };
  const int K = feet.follow_frames;
  int checked = 0;
  double worst_ratio = 0;
  for (const ContactPhase& p : phases) {
    const Leg& g = feet.legs[p.leg];
    for (int j : {g.ankle, g.toe}) {
      for (int i = 1; i <= K; ++i) {
        for (int f : {p.last + i, p.first - i + 1})
          if (f >= 1 && f < target.rows()) {
            EXPECT_NEAR(step(planted, f, j), step(target, f, j), 1e-6) << "phase " << p.first << ".." << p.last << " frame " << f;
            ++checked;
          }
      }
      for (const ContactPhase& q : phases)  // the next contact of the same leg
        if (q.leg == p.leg && q.first > p.last &&
            std::none_of(phases.begin(), phases.end(), [&](const ContactPhase& r) { return r.leg == p.leg && r.first > p.last && r.first < q.first; }))
          for (int f = p.last + 1; f <= q.first; ++f)
            worst_ratio = std::max(worst_ratio, step(planted, f, j) / std::max({step(target, f, j), step(stylized, f, j), 1e-9}));
    }
  }
  EXPECT_GE(checked, 8 * 2 * K);
  std::cout << "largest swing step over the longer of target's and stylized: x" << worst_ratio << "\n";
  EXPECT_LE(worst_ratio, 1.15);
}
