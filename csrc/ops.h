// Declarations of ltnet's CPU kernels; registered with torch in register.cpp.
// Shape letters: B batch, C channels, D disparity bins, H x W feature map, K selected bins.
#pragma once

#include <ATen/ATen.h>

#include <algorithm>
#include <cstdint>
#include <string>
#include <tuple>

namespace ltnet {

// corr_left, corr_right: (B, 1, D, H, W) from feat_left, feat_right: (B, C, H, W).
std::tuple<at::Tensor, at::Tensor> correlation_volumes(const at::Tensor& feat_left, const at::Tensor& feat_right,
                                                       int64_t max_disp);
// Gradients to (feat_left, feat_right) from the gradients of (corr_left, corr_right).
std::tuple<at::Tensor, at::Tensor> correlation_volumes_backward(const at::Tensor& grad_left,
                                                                const at::Tensor& grad_right,
                                                                const at::Tensor& feat_left,
                                                                const at::Tensor& feat_right, int64_t max_disp);

// (B, C, D, H, W) = attn (B, C, D, H, W) * target (B, C, H, W) shifted by d towards `side`.
at::Tensor geometry_target_volume(const at::Tensor& attn, const at::Tensor& target, c10::string_view side);
// Gradients to (attn, target).
std::tuple<at::Tensor, at::Tensor> geometry_target_volume_backward(const at::Tensor& grad_out, const at::Tensor& attn,
                                                                   const at::Tensor& target, c10::string_view side);

// (B, 1, H, W) soft-argmin over the k largest of cost (B, D, H, W).
at::Tensor topk_soft_argmin(const at::Tensor& cost, int64_t k);
// Gradient to cost (B, D, H, W); nonzero only at the k selected bins.
at::Tensor topk_soft_argmin_backward(const at::Tensor& grad_out, const at::Tensor& cost, int64_t k);

// (warped, valid), each (B, 1, H, W), from disp (B, 1, H, W).
std::tuple<at::Tensor, at::Tensor> forward_warp(const at::Tensor& disp, c10::string_view to, c10::string_view rounding);
// Gradient to disp: each winning source receives its target's gradient.
at::Tensor forward_warp_backward(const at::Tensor& grad_warped, const at::Tensor& disp, c10::string_view to,
                                 c10::string_view rounding);

namespace detail {

// Shared argument checks; messages read "<op>: <argument> must be ..., got ...".
std::string shape_string(const at::Tensor& t);
void check_floating(const char* op, const char* name, const at::Tensor& t);
void check_cpu(const char* op, const char* name, const at::Tensor& t);
void check_rank(const char* op, const char* name, const at::Tensor& t, int64_t rank, const char* expected);

// Inner-loop iterations one parallel task should do at least: below it, starting a thread costs
// more than it saves, so small inputs stay on the calling thread.
constexpr int64_t kGrainWork = 32768;

// at::parallel_for grain in rows, for rows that cost `work_per_row` inner-loop iterations each.
inline int64_t grain_rows(int64_t work_per_row) {
  return std::max<int64_t>(1, kGrainWork / std::max<int64_t>(1, work_per_row));
}

}  // namespace detail

}  // namespace ltnet
