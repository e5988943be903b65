// The array types every stage shares: 2-D points one per row -- mesh vertices and skeleton joints
// alike, in pixels (x right, y down; NaN = a joint that is absent) -- and triangle index triples.
#pragma once

#include <Eigen/Core>

namespace toonsynth {

using Points = Eigen::Matrix<double, Eigen::Dynamic, 2, Eigen::RowMajor>;    // N x 2 float64 (x, y)
using Triangles = Eigen::Matrix<int, Eigen::Dynamic, 3, Eigen::RowMajor>;  // T x 3 vertex indices

}  // namespace toonsynth
