#include <stdexcept>

#include <pybind11/stl.h>

#include "bind_common.hpp"
#include "bind_mesh.hpp"
#include "bind_stages.hpp"
#include "bind_target_frame.hpp"
#include "toonsynth/rectified_synthesis.hpp"

namespace toonsynth::bind {
void bind_rectified_synthesis(py::module_& m) {
  m.def(
      "synthesize_rectified",
      [](const PuppetPoser& p, const std::vector<double>& weights, const py::sequence& source_joints,
         const py::sequence& meshes, const py::object& residuals, const py::object& crops, const py::object& painted,
         const py::array& target_joints, std::pair<int, int> size, double sigma_space, const std::vector<int>& draw_order,
         const py::object& layer_weights, uint64_t seed, const SynthesisParams& params,
         const py::object& progress, CancelFlag* cancel) {
        if (painted.is_none()) fail("painted", "rectified synthesis needs the voted PaintedFrames");
        if (crops.is_none()) fail("crops", "rectified synthesis needs the layer crops");
        VotedFrames vote = voted_frames_from_python(p, weights, source_joints, meshes, residuals, py::none(), crops,
                                                    painted, layer_weights);
        GuideOptions o;
        o.mode = BlendMode::Full;
        o.size = cv::Size(size.first, size.second);
        o.sigma_space = sigma_space;
        o.draw_order = draw_order;
        SynthesisParams sp = params;  // the renderer's settings, guide weights included; this frame's seed
        sp.seed = seed;
        Points target = points_from_array(target_joints, "target_joints");
        Progress prog = make_progress(progress, cancel);
        TargetGuides g;
        RectifiedSynthesisResult r;
        {
          py::gil_scoped_release nogil;
          try {
            g = target_guides(p, vote, target, o, prog.sub(0.0, 0.1));
            r = synthesize_rectified(p, vote, g, o, sp, prog.sub(0.1, 1.0));
          } catch (const std::invalid_argument& e) {
            py::gil_scoped_acquire gil;
            throw py::value_error(e.what());
          }
        }
        py::dict out;
        out["image"] = array_from_mat(r.image);
        out["labels"] = array_from_mat(r.labels);
        out["rectified_frame"] = r.rectified_frame;
        out["rgba"] = array_from_mat(g.render.rgba);
        out["guide_labels"] = array_from_mat(g.render.labels);
        out["seg"] = array_from_mat(g.seg);
        out["app"] = array_from_mat(g.app);
        py::list posed;
        for (const auto& v : g.posed) posed.append(array_from_points(v));
        out["posed"] = posed;
        return out;
      },
      py::arg("poser"), py::arg("weights"), py::arg("source_joints"), py::arg("meshes"),
      py::arg("residuals") = py::none(), py::arg("crops"), py::arg("painted"), py::arg("target_joints"), py::arg("size"),
      py::arg("sigma_space") = 5.0, py::arg("draw_order") = std::vector<int>{}, py::arg("layer_weights") = py::none(),
      py::arg("seed") = 0, py::arg("params") = SynthesisParams(),
      py::arg("progress") = py::none(), py::arg("cancel") = nullptr,
      "One target frame synthesised per layer in the pixels of a voted painted frame drawn by the vote (seed;\n"
      "sigma_space flattens the odds) and carried into the target by the layer's composed maps\n"
      "(docs/synthesis.md, Rotation). The vote arguments are target_guides' (FULL mode, painted and crops\n"
      "required); params (a SynthesisParams, guide weights G_seg, G_app included) are the synthesis' settings,\n"
      "seed this frame's.\n"
      "Returns dict image (H, W, 4) uint8 straight RGBA, labels (H, W) int32, rectified_frame (per layer the\n"
      "vote index whose paint it shows, -1 = not drawn), and target_guides' rgba, guide_labels, seg, app, posed.");
}

}  // namespace toonsynth::bind
