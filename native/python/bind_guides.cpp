#include <pybind11/stl.h>

#include "bind_common.hpp"
#include "bind_stages.hpp"
#include "toonsynth/guides.hpp"

namespace toonsynth::bind {

void bind_guides(py::module_& m) {
  m.def(
      "segmentation_guide",
      [](const py::array& labels) { return array_from_mat(segmentation_guide(mat_from_array(labels, "labels", 1, 1))); },
      py::arg("labels"), "G_seg: (H, W) int32 labels -> (H, W, 3) uint8 RGB palette colours.");
  m.def(
      "appearance_guide",
      [](const py::array& rgba, const py::array& labels, double sigma_space) {
        cv::Mat img = mat_from_array(rgba, "rgba", 4, 4), lab = mat_from_array(labels, "labels", 1, 1);
        if (img.depth() == CV_8U) img.convertTo(img, CV_32F, 1.0 / 255.0);
        cv::Mat out;
        {
          py::gil_scoped_release nogil;
          out = appearance_guide(img, lab, sigma_space);
        }
        return array_from_mat(out);
      },
      py::arg("rgba"), py::arg("labels"), py::arg("sigma_space") = kAppearanceSigmaSpace,
      "G_app: joint bilateral smoothing of rgba (H, W, 4) with joint image G_seg, per label (layers never\n"
      "mix). Returns (H, W, 4) float32 straight alpha, zero on the background.");
}

}  // namespace toonsynth::bind
