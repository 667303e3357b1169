// Declarations of ltnet's CPU kernels; registered with torch in register.cpp.
// Shape letters: B batch, C channels, D disparity bins, H x W feature map, K selected bins.
//
// Only torch's stable ABI is used (torch/csrc/stable, torch/headeronly), compiled for
// TORCH_TARGET_VERSION (CMakeLists.txt), so one build loads into every torch release from that
// version on. Non-stable headers (ATen, c10) refuse to compile under TORCH_TARGET_VERSION.
#pragma once

#include <torch/csrc/stable/tensor.h>
#include <torch/headeronly/core/Dispatch_v2.h>
#include <torch/headeronly/core/ScalarType.h>
#include <torch/headeronly/util/BFloat16.h>

#include <algorithm>
#include <array>
#include <cstdint>
#include <sstream>
#include <stdexcept>
#include <string>
#include <string_view>
#include <tuple>

namespace ltnet {

using torch::stable::Tensor;

// corr_left, corr_right: (B, 1, D, H, W) from feat_left, feat_right: (B, C, H, W).
std::tuple<Tensor, Tensor> correlation_volumes(const Tensor& feat_left, const Tensor& feat_right, int64_t max_disp);
// Gradients to (feat_left, feat_right) from the gradients of (corr_left, corr_right).
std::tuple<Tensor, Tensor> correlation_volumes_backward(const Tensor& grad_left, const Tensor& grad_right,
                                                        const Tensor& feat_left, const Tensor& feat_right,
                                                        int64_t max_disp);

// (B, C, D, H, W) = attn (B, C, D, H, W) * target (B, C, H, W) shifted by d towards `side`.
Tensor geometry_target_volume(const Tensor& attn, const Tensor& target, std::string_view side);
// Gradients to (attn, target).
std::tuple<Tensor, Tensor> geometry_target_volume_backward(const Tensor& grad_out, const Tensor& attn,
                                                           const Tensor& target, std::string_view side);

// (B, 1, H, W) soft-argmin over the k largest of cost (B, D, H, W).
Tensor topk_soft_argmin(const Tensor& cost, int64_t k);
// Gradient to cost (B, D, H, W); nonzero only at the k selected bins.
Tensor topk_soft_argmin_backward(const Tensor& grad_out, const Tensor& cost, int64_t k);

// (warped, valid), each (B, 1, H, W), from disp (B, 1, H, W).
std::tuple<Tensor, Tensor> forward_warp(const Tensor& disp, std::string_view to, std::string_view rounding);
// Gradient to disp: each winning source receives its target's gradient.
Tensor forward_warp_backward(const Tensor& grad_warped, const Tensor& disp, std::string_view to,
                             std::string_view rounding);

// Message arguments are evaluated only when the check fails.
#define LTNET_CHECK_IMPL(exception, cond, ...)       \
  do {                                               \
    if (!(cond)) [[unlikely]]                        \
      ::ltnet::detail::fail<exception>(__VA_ARGS__); \
  } while (false)
// A bad shape or value: ValueError in Python.
#define LTNET_CHECK_VALUE(cond, ...) LTNET_CHECK_IMPL(std::invalid_argument, cond, __VA_ARGS__)
// A bad dtype: TypeError from the wrappers, RuntimeError from the kernel (see detail::fail).
#define LTNET_CHECK_TYPE(cond, ...) LTNET_CHECK_IMPL(std::runtime_error, cond, __VA_ARGS__)
// Anything else: RuntimeError.
#define LTNET_CHECK(cond, ...) LTNET_CHECK_IMPL(std::runtime_error, cond, __VA_ARGS__)

// Runs BODY (a lambda) with scalar_t bound to the C++ type of DTYPE: float, double or BFloat16.
#define LTNET_DISPATCH_FLOATING(DTYPE, NAME, BODY) \
  THO_DISPATCH_V2(DTYPE, NAME, AT_WRAP(BODY), AT_FLOATING_TYPES, torch::headeronly::ScalarType::BFloat16)

namespace detail {

// The stable ABI has no c10::ValueError or c10::TypeError, so the checks throw standard exceptions,
// with exactly the contract's message (STD_TORCH_CHECK would prefix function, file and line).
// pybind11, under torch.ops, turns std::invalid_argument into ValueError; no standard exception
// becomes a TypeError, so dtype errors reach torch.ops.ltnet.* as RuntimeError. The Python wrappers
// (ltnet/ops/_checks.py) raise the contract's ValueError / TypeError, in the same words, before the
// kernel is reached.
template <typename Exception, typename... Args>
[[noreturn]] void fail(const Args&... args) {
  std::ostringstream out;
  (out << ... << args);
  throw Exception(out.str());
}

// The type the arithmetic runs in, as at::opmath_type (not header-only): float for bfloat16.
template <typename scalar_t>
struct OpMath {
  using type = scalar_t;
};
template <>
struct OpMath<torch::headeronly::BFloat16> {
  using type = float;
};
template <typename scalar_t>
using opmath_t = typename OpMath<scalar_t>::type;

// Shared argument checks; messages read "<op>: <argument> must be ..., got ...".
std::string shape_string(const Tensor& t);
std::string device_string(const Tensor& t);
void check_floating(const char* op, const char* name, const Tensor& t);
void check_cpu(const char* op, const char* name, const Tensor& t);
void check_rank(const char* op, const char* name, const Tensor& t, int64_t rank, const char* expected);

// The four strides of a rank-4 tensor, read once: each stable-ABI accessor is a call into libtorch,
// too dear for a loop over rows.
inline std::array<int64_t, 4> strides4(const Tensor& t) {
  const auto s = t.strides();
  return {s[0], s[1], s[2], s[3]};
}

// Inner-loop iterations one parallel task should do at least: below it, starting a thread costs
// more than it saves, so small inputs stay on the calling thread.
constexpr int64_t kGrainWork = 32768;

// parallel_for grain in rows, for rows that cost `work_per_row` inner-loop iterations each.
inline int64_t grain_rows(int64_t work_per_row) {
  return std::max<int64_t>(1, kGrainWork / std::max<int64_t>(1, work_per_row));
}

}  // namespace detail

}  // namespace ltnet
