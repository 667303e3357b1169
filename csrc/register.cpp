// Operator schemas and CPU implementations of the ltnet library, plus the Python module stub.
// Autograd and fake (meta) kernels are registered from Python, next to each op's wrapper:
// ltnet/ops/<op>.py (torch.library.register_autograd and register_fake).
// The backward ops are private (leading underscore, as torchvision's _roi_align_backward): autograd
// calls them; they are not part of the public API.
// Registration goes through the stable ABI (STABLE_TORCH_LIBRARY, boxed kernels), so no C++ type
// of libtorch crosses into this library.
#include <Python.h>
#include <torch/csrc/stable/library.h>

#include <cstdint>
#include <sstream>
#include <string>

#include "ops.h"

namespace ltnet::detail {

std::string shape_string(const Tensor& t) {
  std::ostringstream out;
  out << "(";
  for (int64_t i = 0; i < t.dim(); ++i) out << (i ? ", " : "") << t.size(i);
  out << (t.dim() == 1 ? ",)" : ")");
  return out.str();
}

// As torch prints a device ("meta", "cuda:0"); the stable Device has no printer of its own.
std::string device_string(const Tensor& t) {
  using torch::headeronly::DeviceType;
  const auto device = t.device();
  std::string name;
  switch (device.type()) {
    case DeviceType::CPU:
      name = "cpu";
      break;
    case DeviceType::CUDA:
      name = "cuda";
      break;
    case DeviceType::HIP:
      name = "hip";
      break;
    case DeviceType::XPU:
      name = "xpu";
      break;
    case DeviceType::MPS:
      name = "mps";
      break;
    case DeviceType::Meta:
      name = "meta";
      break;
    case DeviceType::MTIA:
      name = "mtia";
      break;
    default:
      name = "device type " + std::to_string(static_cast<int>(device.type()));
  }
  return device.index() >= 0 ? name + ":" + std::to_string(device.index()) : name;
}

void check_floating(const char* op, const char* name, const Tensor& t) {
  using torch::headeronly::ScalarType;
  const auto dtype = t.scalar_type();
  LTNET_CHECK_TYPE(dtype == ScalarType::Float || dtype == ScalarType::Double || dtype == ScalarType::BFloat16, op, ": ",
                   name, " must be float32, float64 or bfloat16, got ", dtype);
}

void check_cpu(const char* op, const char* name, const Tensor& t) {
  LTNET_CHECK(t.is_cpu(), op, ": ", name, " must be a CPU tensor for the native kernel, got ", device_string(t));
}

void check_rank(const char* op, const char* name, const Tensor& t, int64_t rank, const char* expected) {
  LTNET_CHECK_VALUE(t.dim() == rank, op, ": ", name, " must be ", expected, ", got ", shape_string(t));
}

}  // namespace ltnet::detail

STABLE_TORCH_LIBRARY(ltnet, m) {
  m.def("correlation_volumes(Tensor feat_left, Tensor feat_right, int max_disp) -> (Tensor, Tensor)");
  m.def(
      "_correlation_volumes_backward(Tensor grad_left, Tensor grad_right, Tensor feat_left, "
      "Tensor feat_right, int max_disp) -> (Tensor, Tensor)");
  m.def("geometry_target_volume(Tensor attn, Tensor target, str side) -> Tensor");
  m.def(
      "_geometry_target_volume_backward(Tensor grad_out, Tensor attn, Tensor target, str side) "
      "-> (Tensor, Tensor)");
  m.def("topk_soft_argmin(Tensor cost, int k) -> Tensor");
  m.def("_topk_soft_argmin_backward(Tensor grad_out, Tensor cost, int k) -> Tensor");
  m.def("forward_warp(Tensor disp, str to, str rounding) -> (Tensor, Tensor)");
  m.def("_forward_warp_backward(Tensor grad_warped, Tensor disp, str to, str rounding) -> Tensor");
}

STABLE_TORCH_LIBRARY_IMPL(ltnet, CPU, m) {
  m.impl("correlation_volumes", TORCH_BOX(&ltnet::correlation_volumes));
  m.impl("_correlation_volumes_backward", TORCH_BOX(&ltnet::correlation_volumes_backward));
  m.impl("geometry_target_volume", TORCH_BOX(&ltnet::geometry_target_volume));
  m.impl("_geometry_target_volume_backward", TORCH_BOX(&ltnet::geometry_target_volume_backward));
  m.impl("topk_soft_argmin", TORCH_BOX(&ltnet::topk_soft_argmin));
  m.impl("_topk_soft_argmin_backward", TORCH_BOX(&ltnet::topk_soft_argmin_backward));
  m.impl("forward_warp", TORCH_BOX(&ltnet::forward_warp));
  m.impl("_forward_warp_backward", TORCH_BOX(&ltnet::forward_warp_backward));
}

// `import ltnet._C` loads this library, which runs the registrations above; the module itself is empty.
// PyMODINIT_FUNC exports it: everything else in the library has hidden visibility (CMakeLists.txt).
PyMODINIT_FUNC PyInit__C(void) {
  // Every field spelled out (no methods, slots or state), which also keeps -Wextra quiet.
  static struct PyModuleDef module = {
      PyModuleDef_HEAD_INIT, "_C", nullptr, -1, nullptr, nullptr, nullptr, nullptr, nullptr};
  return PyModule_Create(&module);
}
