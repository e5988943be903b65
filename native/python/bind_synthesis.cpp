#include <stdexcept>

#include <pybind11/stl.h>

#include "bind_common.hpp"
#include "bind_stages.hpp"
#include "toonsynth/synthesis.hpp"

namespace toonsynth::bind {

namespace {

bool is_sequence(const py::handle& h) { return py::isinstance<py::list>(h) || py::isinstance<py::tuple>(h); }

std::vector<cv::Mat> mats_from_list(const py::handle& seq, const std::string& name) {
  if (!is_sequence(seq)) fail(name, "expected a list of H x W x C image arrays");
  std::vector<cv::Mat> out;
  size_t i = 0;
  for (const py::handle& item : seq) {
    const std::string item_name = name + "[" + std::to_string(i++) + "]";
    if (!py::isinstance<py::array>(item)) fail(item_name, "expected an image array");
    out.push_back(mat_from_array(py::reinterpret_borrow<py::array>(item), item_name));
  }
  return out;
}

}  // namespace

void bind_synthesis(py::module_& m) {
  // Bound as a class (as RegistrationParams is): its defaults are the struct's own, written once.
  py::class_<SynthesisParams>(m, "SynthesisParams",
                              "Guided synthesis parameters; defaults are EbSynth's (synthesis.hpp).\n"
                              "SynthesisParams(**fields) sets the fields named; SynthesisParams(other) copies.")
      .def(py::init([](const py::kwargs& fields) {
             auto p = std::make_unique<SynthesisParams>();
             py::object view = py::cast(p.get(), py::return_value_policy::reference);
             for (auto item : fields) py::setattr(view, item.first, item.second);  // unknown names: AttributeError
             return p;
           }))
      .def(py::init<const SynthesisParams&>(), py::arg("other"))
      .def_readwrite("style_weight", &SynthesisParams::style_weight, "weight of the style term")
      .def_readwrite("guide_weights", &SynthesisParams::guide_weights,
                     "one weight per guide (empty = 1/#guides each; ToonSynth uses G_seg 2, G_app 1)")
      .def_readwrite("uniformity", &SynthesisParams::uniformity, "weight of the uniformity term")
      .def_readwrite("patch_size", &SynthesisParams::patch_size, "odd, >= 3")
      .def_readwrite("pyramid_levels", &SynthesisParams::pyramid_levels, "-1 = as many as fit")
      .def_readwrite("search_vote_iters", &SynthesisParams::search_vote_iters, "search + vote rounds per level")
      .def_readwrite("patchmatch_iters", &SynthesisParams::patchmatch_iters, "PatchMatch passes per search")
      .def_readwrite("stop_threshold", &SynthesisParams::stop_threshold, "8-bit units; 0 = never rest a pixel")
      .def_readwrite("extra_pass_3x3", &SynthesisParams::extra_pass_3x3, "a last finest round with 3x3 patches")
      .def_readwrite("seed", &SynthesisParams::seed, "every random choice derives from it")
      .def_readwrite("threads", &SynthesisParams::threads, "0 = all cores; the result does not depend on it");

  m.def(
      "synthesize",
      [](const py::object& style, const py::object& source_guides, const py::object& target_guides,
         const py::object& mask, const SynthesisParams& params, const py::object& progress, CancelFlag* cancel) {
        // one exemplar (style array, list of guides) or several (list of styles, list of guide lists)
        std::vector<SynthesisExemplar> exemplars;
        if (py::isinstance<py::array>(style)) {
          exemplars.push_back({mat_from_array(style.cast<py::array>(), "style"), mats_from_list(source_guides, "source_guides")});
        } else if (is_sequence(style)) {
          const py::sequence styles = style.cast<py::sequence>();
          if (!is_sequence(source_guides) || py::len(source_guides) != py::len(styles))
            fail("source_guides", "with a list of styles, give one list of guides per style");
          const py::sequence guides = source_guides.cast<py::sequence>();
          for (size_t e = 0; e < py::len(styles); ++e) {
            const std::string idx = "[" + std::to_string(e) + "]";
            if (!py::isinstance<py::array>(styles[e])) fail("style" + idx, "expected an image array");
            exemplars.push_back({mat_from_array(styles[e].cast<py::array>(), "style" + idx),
                                 mats_from_list(guides[e], "source_guides" + idx)});
          }
        } else {
          fail("style", "expected an image array or a list of them");
        }
        const std::vector<cv::Mat> targets = mats_from_list(target_guides, "target_guides");
        const cv::Mat mask_mat = mask.is_none() ? cv::Mat() : mat_from_array(mask.cast<py::array>(), "mask");
        const Progress prog = make_progress(progress, cancel);
        SynthesisResult res;
        {
          py::gil_scoped_release nogil;
          try {
            res = synthesize(exemplars, targets, mask_mat, params, prog);
          } catch (const std::invalid_argument& e) {
            py::gil_scoped_acquire gil;
            throw py::value_error(e.what());
          }
        }
        return py::make_tuple(array_from_mat(res.image), array_from_mat(res.nnf));
      },
      py::arg("style"), py::arg("source_guides"), py::arg("target_guides"), py::arg("mask") = py::none(),
      py::arg("params") = SynthesisParams(), py::arg("progress") = py::none(), py::arg("cancel") = nullptr,
      "Guided patch-based synthesis (StyLit class) with EbSynth's cost and defaults.\n\n"
      "style: H x W x C array (uint8/uint16/float32 in [0,1], 1..4 channels), or a list of them (several\n"
      "  exemplars, e.g. the voted source frames). source_guides: list of guide arrays for the style (or one\n"
      "  such list per style). target_guides: list of the matching target guides (same order, channels).\n"
      "params: SynthesisParams (guide weights, patch size, uniformity, seed, ...; defaults EbSynth's).\n"
      "mask: optional target foreground (H x W); only it is synthesised and it becomes the output's alpha.\n"
      "Returns (image, nnf): the output in the style's dtype, and an H x W x 3 int32 array of (exemplar,\n"
      "x, y) of the source pixel each output pixel came from (-1 outside the mask).\n"
      "Same seed, same output whatever `threads`. Raises ValueError naming the bad argument.");
}

}  // namespace toonsynth::bind
