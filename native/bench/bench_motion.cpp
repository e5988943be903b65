// Motion search + vote at the size the issue sets: 2,000 source frames x 10,000 target frames,
// 31 joints, N = 4. Smooth random trajectories (a random walk per joint) stand in for mocap: the
// search is exhaustive, so its cost does not depend on the content.
#include <benchmark/benchmark.h>
#include <omp.h>

#include <random>

#include "toonsynth/motion.hpp"

using namespace toonsynth;

namespace {

Skeleton2D chain_skeleton(int J) {
  Skeleton2D s;
  for (int j = 0; j < J; ++j) {
    s.names.push_back("j" + std::to_string(j));
    s.parents.push_back(j - 1);
  }
  return s;
}

Frames random_walk(int F, int J, unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> step(0, 2);
  Frames x(F, 2 * J);
  for (int c = 0; c < 2 * J; ++c) x(0, c) = 500 + 20 * step(rng);
  for (int f = 1; f < F; ++f)
    for (int c = 0; c < 2 * J; ++c) x(f, c) = x(f - 1, c) + step(rng);
  return x;
}

void BM_SearchAndVote(benchmark::State& state) {
  const int FS = static_cast<int>(state.range(0)), FT = static_cast<int>(state.range(1));
  const int J = static_cast<int>(state.range(2)), N = 4;
  const Skeleton2D s = chain_skeleton(J);
  const Frames source = random_walk(FS, J, 1), target = random_walk(FT, J, 2);
  SearchOptions opt;
  opt.window_radius = N;
  for (auto _ : state) {
    const SearchResult r = search_windows(s, source, s, target, opt);
    const Vote v = vote_windows(r.best_source, FS, N);
    benchmark::DoNotOptimize(v.weight.data());
  }
  state.counters["threads"] = omp_get_max_threads();
  state.counters["pairs/s"] = benchmark::Counter(static_cast<double>(FS) * FT, benchmark::Counter::kIsIterationInvariantRate);
}

void BM_Vote(benchmark::State& state) {
  const int FS = 2000, FT = 10000, N = 4;
  std::mt19937 rng(3);
  Eigen::VectorXi best(FT);
  for (int k = 0; k < FT; ++k) best[k] = static_cast<int>(rng() % FS);
  for (auto _ : state) benchmark::DoNotOptimize(vote_windows(best, FS, N).weight.data());
}

}  // namespace

BENCHMARK(BM_SearchAndVote)->Args({2000, 10000, 31})->Args({500, 2000, 18})->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_Vote)->Unit(benchmark::kMillisecond)->UseRealTime();
