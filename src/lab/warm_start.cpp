#include "bayes_stereo/lab/warm_start.hpp"

#include <string>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {

int warmStart(GcNet& to, const GcNet& from) {
  torch::NoGradGuard no_grad;
  int copied = 0;
  auto copyAll = [&](const torch::OrderedDict<std::string, torch::Tensor>& dst,
                     const torch::OrderedDict<std::string, torch::Tensor>& src) {
    for (const auto& item : dst) {
      const std::string& name = item.key();
      const torch::Tensor* s = src.find(name);
      if (!s) {
        if (name.rfind("refine.", 0) == 0) continue;  // a new refinement: fresh (identity)
        throw ModelLoadError("warm start: '" + name + "' is not in the source network");
      }
      torch::Tensor d = item.value();
      if (d.sizes() == s->sizes()) {
        d.copy_(*s);
      } else if (d.dim() == s->dim() && d.dim() >= 2 && d.size(0) == s->size(0) &&
                 d.size(1) > s->size(1) && d.sizes().slice(2) == s->sizes().slice(2)) {
        // New input channels: the old ones keep their weights, the new ones start at zero mean
        // (their posterior std keeps its fresh initial value), so the output is unchanged.
        const bool is_rho = name.size() >= 10 && name.substr(name.size() - 10) == "weight_rho";
        if (!is_rho) d.narrow(1, s->size(1), d.size(1) - s->size(1)).zero_();
        d.narrow(1, 0, s->size(1)).copy_(*s);
      } else {
        throw ModelLoadError("warm start: '" + name + "' has shape " + c10::str(d.sizes()) +
                             " here but " + c10::str(s->sizes()) + " in the source network");
      }
      ++copied;
    }
  };
  copyAll(to->named_parameters(true), from->named_parameters(true));
  copyAll(to->named_buffers(true), from->named_buffers(true));
  return copied;
}

}  // namespace bayes_stereo::core
