// Progress reporting and cancellation shared by every long native call.
#pragma once

#include <atomic>
#include <functional>
#include <stdexcept>
#include <string>

namespace toonsynth {

// Thrown by a long call when its cancel flag is set; the caller's partial results are discarded.
struct Cancelled : std::runtime_error {
  Cancelled() : std::runtime_error("cancelled") {}
};

// A long call reports fractions in [0, 1] and polls the cancel flag between units of work.
// report() is only ever called from the thread that entered the long call (never from OpenMP
// workers), so a Python callback behind it can safely take the GIL.
class Progress {
 public:
  Progress() = default;
  Progress(std::function<void(double)> on_progress, const std::atomic<bool>* cancel)
      : on_progress_(std::move(on_progress)), cancel_(cancel) {}

  void report(double fraction) const {
    if (on_progress_) on_progress_(fraction < 0 ? 0 : (fraction > 1 ? 1 : fraction));
  }
  bool cancelled() const { return cancel_ && cancel_->load(std::memory_order_relaxed); }
  void throw_if_cancelled() const {
    if (cancelled()) throw Cancelled();
  }

  // A sub-range [lo, hi] of this progress, for a stage inside a larger call.
  Progress sub(double lo, double hi) const {
    if (!on_progress_) return Progress(nullptr, cancel_);
    auto parent = on_progress_;
    return Progress([parent, lo, hi](double f) { parent(lo + (hi - lo) * f); }, cancel_);
  }

 private:
  std::function<void(double)> on_progress_;
  const std::atomic<bool>* cancel_ = nullptr;
};

}  // namespace toonsynth
