// Test fixture shared by the blend, posing, raster and target-frame tests: a regular triangle lattice.
#pragma once

#include "toonsynth/blend.hpp"

namespace toonsynth::testing {

struct Lattice {
  Points v;
  Triangles t;
};

// (nx + 1) x (ny + 1) vertices with spacing h from origin, two triangles per cell: (a, b, d), (a, d, c).
inline Lattice lattice(int nx, int ny, double h, Eigen::Vector2d origin = {10, 10}) {
  Lattice m;
  m.v.resize((nx + 1) * (ny + 1), 2);
  for (int j = 0; j <= ny; ++j)
    for (int i = 0; i <= nx; ++i) m.v.row(j * (nx + 1) + i) << origin.x() + i * h, origin.y() + j * h;
  m.t.resize(2 * nx * ny, 3);
  int n = 0;
  for (int j = 0; j < ny; ++j)
    for (int i = 0; i < nx; ++i) {
      const int a = j * (nx + 1) + i, b = a + 1, c = a + nx + 1, d = c + 1;
      m.t.row(n++) << a, b, d;
      m.t.row(n++) << a, d, c;
    }
  return m;
}

}  // namespace toonsynth::testing
