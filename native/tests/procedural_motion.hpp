// Procedural 2D side-view walks and runs on the canonical skeleton, for the motion tests: planted
// stance feet (exactly still), swinging feet on an arc, knees by two-bone IK, swinging arms.
#pragma once

#include <cmath>

#include "toonsynth/skeleton.hpp"

namespace toonsynth::test {

inline Skeleton2D canonical_skeleton() {
  return {{"pelvis", "spine", "neck", "head", "l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow",
           "r_wrist", "l_hip", "l_knee", "l_ankle", "l_toe", "r_hip", "r_knee", "r_ankle", "r_toe"},
          {-1, 0, 1, 2, 2, 4, 5, 2, 7, 8, 0, 10, 11, 12, 0, 14, 15, 16}};
}

struct Gait {
  double period = 32;        // frames per cycle
  double stance = 0.6;       // fraction of the cycle a foot is planted
  double speed = 4;          // px per frame, +x
  double lift = 30;          // swing foot height
  double hip_height = 180;   // pelvis above the ankle line
  double arm_swing = 0.5;    // rad
  double ramp = 0;           // arm swing and step height grow by this fraction over `ramp_frames`,
                             // so that no two windows are alike (slower limbs though)
  double lean_ramp = 0;      // the lean grows by this many rad over `ramp_frames`: unique windows
                             // by pose alone, whatever the speed
  double ramp_frames = 1;
  double lean = 0.05;        // forward lean of the spine, rad
  double thigh = 100, shin = 100, foot = 26;
  double ground = 500;       // y of the ground line (toes touch it)
};

inline Gait run_gait() {
  Gait g;
  g.period = 20;
  g.stance = 0.35;
  g.speed = 9;
  g.lift = 45;
  g.hip_height = 170;
  g.arm_swing = 0.9;
  g.lean = 0.2;
  return g;
}

// Joint positions at time t (frames; any real t).
inline Points gait_pose(const Gait& g, double t) {
  Points x(18, 2);
  const double kPi = 3.14159265358979323846;
  const double bob = 3 * std::cos(4 * kPi * t / g.period);
  const Eigen::Vector2d pelvis(100 + g.speed * t, g.ground - 8 - g.hip_height + bob);
  x.row(0) = pelvis;
  const double lean = g.lean + g.lean_ramp * std::min(1.0, t / g.ramp_frames);
  const Eigen::Vector2d up(std::sin(lean), -std::cos(lean));
  x.row(1) = pelvis + 60 * up;
  x.row(2) = pelvis + 120 * up;
  x.row(3) = pelvis + 150 * up;
  const double growth = 1 + g.ramp * std::min(1.0, t / g.ramp_frames);
  const double swing = g.arm_swing * growth;
  for (int side = 0; side < 2; ++side) {
    const double phase = 2 * kPi * t / g.period + side * kPi;
    // Arms swing opposite to the legs: the left arm forward while the right leg is forward.
    const double upper = -swing * std::sin(phase), lower = upper - 0.3 - 0.3 * std::cos(phase);
    const int s = side == 0 ? 4 : 7;
    x.row(s) = x.row(2) + Eigen::Vector2d(side == 0 ? 2 : -2, 5).transpose();
    x.row(s + 1) = x.row(s) + 55 * Eigen::Vector2d(std::sin(upper), std::cos(upper)).transpose();
    x.row(s + 2) = x.row(s + 1) + 50 * Eigen::Vector2d(std::sin(-lower), std::cos(lower)).transpose();
  }
  for (int side = 0; side < 2; ++side) {
    const int h = side == 0 ? 10 : 14;
    const Eigen::Vector2d hip = pelvis + Eigen::Vector2d(side == 0 ? 3 : -3, 6);
    // Leg phase u in [0,1): planted for u < stance, mid-stance at u = stance/2.
    const double offset = side * g.period / 2;
    const double c = std::floor((t + offset) / g.period), u = (t + offset) / g.period - c;
    const double plant = 100 + g.speed * ((c + g.stance / 2) * g.period - offset) + 3 * (side == 0 ? 1 : -1);
    Eigen::Vector2d ankle(plant, g.ground - 8);
    double toe_angle = std::atan2(8, g.foot);  // flat foot: the toe on the ground line
    if (u >= g.stance) {
      const double s = (u - g.stance) / (1 - g.stance), ease = s * s * (3 - 2 * s);
      ankle.x() += g.speed * g.period * ease;
      ankle.y() -= g.lift * growth * std::sin(kPi * s);
      toe_angle += 0.4 * std::sin(kPi * s);
    }
    // Knee: two-bone IK, bending forward (+x).
    const Eigen::Vector2d d = ankle - hip;
    const double len = std::min(d.norm(), g.thigh + g.shin - 1e-6);
    const double cos_a = (g.thigh * g.thigh + len * len - g.shin * g.shin) / (2 * g.thigh * len);
    const double a = std::acos(std::max(-1.0, std::min(1.0, cos_a)));
    const double base = std::atan2(d.y(), d.x());
    x.row(h) = hip;
    x.row(h + 1) = hip + g.thigh * Eigen::Vector2d(std::cos(base - a), std::sin(base - a));
    x.row(h + 2) = ankle;
    x.row(h + 3) = ankle + g.foot * Eigen::Vector2d(std::cos(toe_angle), std::sin(toe_angle));
  }
  return x;
}

// Frames t = t0, t0 + dt, ... (F of them).
inline Frames gait_frames(const Gait& g, int F, double t0 = 0, double dt = 1) {
  Frames out(F, 36);
  for (int f = 0; f < F; ++f) set_frame_positions(out, f, gait_pose(g, t0 + f * dt));
  return out;
}

}  // namespace toonsynth::test
