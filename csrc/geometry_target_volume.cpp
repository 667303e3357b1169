// Geometry Target Volume: attention times the other view's features shifted by each disparity.
// side "left":  out[b, c, d, y, x] = attn[b, c, d, y, x] * target[b, c, y, x - d], 0 where x < d;
// side "right": out[b, c, d, y, x] = attn[b, c, d, y, x] * target[b, c, y, x + d], 0 where x + d >= W.
#include <torch/csrc/stable/ops.h>
#include <torch/csrc/stable/tensor.h>

#include <algorithm>
#include <cstdint>
#include <string_view>
#include <tuple>
#include <vector>

#include "ops.h"

namespace ltnet {
namespace {

constexpr const char* kOp = "geometry_target_volume";
constexpr const char* kBackwardOp = "_geometry_target_volume_backward";

// Columns x in [first, last) read target column x + offset (offset = -d for "left", +d for "right").
struct Shift {
  int64_t first, last, offset;
};

inline Shift shift_for(bool left, int64_t d, int64_t W) {
  if (left) return {std::min(d, W), W, -d};
  return {0, std::max<int64_t>(W - d, 0), d};
}

bool parse_side(std::string_view side) {
  LTNET_CHECK_VALUE(side == "left" || side == "right", kOp, ": side must be \"left\" or \"right\", got \"", side, "\"");
  return side == "left";
}

void check_arguments(const Tensor& attn, const Tensor& target) {
  detail::check_rank(kOp, "attn", attn, 5, "(B, C, D, H, W)");
  detail::check_rank(kOp, "target", target, 4, "(B, C, H, W)");
  LTNET_CHECK_VALUE(target.size(0) == attn.size(0) && target.size(1) == attn.size(1) &&
                        target.size(2) == attn.size(3) && target.size(3) == attn.size(4),
                    kOp, ": target must be (B, C, H, W) = (", attn.size(0), ", ", attn.size(1), ", ", attn.size(3),
                    ", ", attn.size(4), ") to match attn ", detail::shape_string(attn), ", got ",
                    detail::shape_string(target));
  detail::check_floating(kOp, "attn", attn);
  LTNET_CHECK_TYPE(target.scalar_type() == attn.scalar_type(), kOp, ": target must have the dtype of attn (",
                   attn.scalar_type(), "), got ", target.scalar_type());
  detail::check_cpu(kOp, "attn", attn);
  detail::check_cpu(kOp, "target", target);
}

// Sizes of one call: attn and out (B, C, D, H, W), target (B, C, H, W).
struct Sizes {
  int64_t B, C, D, H, W;
};

template <typename scalar_t>
void geometry_target_volume_impl(const scalar_t* __restrict__ attn_ptr, const scalar_t* __restrict__ target_ptr,
                                 const Sizes& s, bool left, scalar_t* __restrict__ out_ptr) {
  using acc_t = detail::opmath_t<scalar_t>;
  const int64_t D = s.D, H = s.H, W = s.W;
  // One task per volume row (b, c, d, y).
  torch::stable::parallel_for(0, s.B * s.C * D * H, detail::grain_rows(W), [&](int64_t begin, int64_t end) {
    for (int64_t row = begin; row < end; ++row) {
      const int64_t y = row % H, d = (row / H) % D, bc = row / (H * D);
      const scalar_t* a = attn_ptr + row * W;
      const scalar_t* t = target_ptr + (bc * H + y) * W;
      scalar_t* o = out_ptr + row * W;
      const Shift shift = shift_for(left, d, W);
      for (int64_t x = 0; x < shift.first; ++x) o[x] = scalar_t(0);
      for (int64_t x = shift.first; x < shift.last; ++x) {
        o[x] = static_cast<scalar_t>(static_cast<acc_t>(a[x]) * static_cast<acc_t>(t[x + shift.offset]));
      }
      for (int64_t x = shift.last; x < W; ++x) o[x] = scalar_t(0);
    }
  });
}

template <typename scalar_t>
void geometry_target_volume_backward_impl(const scalar_t* __restrict__ grad_ptr, const scalar_t* __restrict__ attn_ptr,
                                          const scalar_t* __restrict__ target_ptr, const Sizes& s, bool left,
                                          scalar_t* __restrict__ grad_attn_ptr,
                                          scalar_t* __restrict__ grad_target_ptr) {
  using acc_t = detail::opmath_t<scalar_t>;
  const int64_t D = s.D, H = s.H, W = s.W;
  // One task per target row (b, c, y): it owns that row of grad_target and the D rows of
  // grad_attn above it, so the sum over d is a gather with no races.
  torch::stable::parallel_for(0, s.B * s.C * H, detail::grain_rows(W * D), [&](int64_t begin, int64_t end) {
    std::vector<acc_t> sum(W);
    for (int64_t row = begin; row < end; ++row) {
      const int64_t y = row % H, bc = row / H;
      const scalar_t* t = target_ptr + row * W;
      std::fill(sum.begin(), sum.end(), acc_t(0));
      for (int64_t d = 0; d < D; ++d) {
        const int64_t offset = ((bc * D + d) * H + y) * W;
        const scalar_t* a = attn_ptr + offset;
        const scalar_t* g = grad_ptr + offset;
        scalar_t* ga = grad_attn_ptr + offset;
        const Shift shift = shift_for(left, d, W);
        for (int64_t x = 0; x < shift.first; ++x) ga[x] = scalar_t(0);
        for (int64_t x = shift.first; x < shift.last; ++x) {
          const acc_t gx = static_cast<acc_t>(g[x]);
          ga[x] = static_cast<scalar_t>(gx * static_cast<acc_t>(t[x + shift.offset]));
          sum[x + shift.offset] += gx * static_cast<acc_t>(a[x]);
        }
        for (int64_t x = shift.last; x < W; ++x) ga[x] = scalar_t(0);
      }
      scalar_t* gt = grad_target_ptr + row * W;
      for (int64_t x = 0; x < W; ++x) gt[x] = static_cast<scalar_t>(sum[x]);
    }
  });
}

}  // namespace

Tensor geometry_target_volume(const Tensor& attn_in, const Tensor& target_in, std::string_view side) {
  check_arguments(attn_in, target_in);
  const bool left = parse_side(side);
  const int64_t B = attn_in.size(0), C = attn_in.size(1), D = attn_in.size(2), H = attn_in.size(3), W = attn_in.size(4);
  auto out = torch::stable::new_empty(attn_in, {B, C, D, H, W});
  if (out.numel() == 0) return out;
  const auto attn = torch::stable::contiguous(attn_in);
  const auto target = torch::stable::contiguous(target_in);

  LTNET_DISPATCH_FLOATING(attn.scalar_type(), kOp, [&] {
    geometry_target_volume_impl<scalar_t>(attn.const_data_ptr<scalar_t>(), target.const_data_ptr<scalar_t>(),
                                          {B, C, D, H, W}, left, out.mutable_data_ptr<scalar_t>());
  });
  return out;
}

std::tuple<Tensor, Tensor> geometry_target_volume_backward(const Tensor& grad_out_in, const Tensor& attn_in,
                                                           const Tensor& target_in, std::string_view side) {
  check_arguments(attn_in, target_in);
  const bool left = parse_side(side);
  LTNET_CHECK_VALUE(grad_out_in.sizes() == attn_in.sizes(), kBackwardOp, ": grad_out must be ",
                    detail::shape_string(attn_in), ", got ", detail::shape_string(grad_out_in));
  const int64_t B = attn_in.size(0), C = attn_in.size(1), D = attn_in.size(2), H = attn_in.size(3), W = attn_in.size(4);
  auto grad_attn = torch::stable::new_empty(attn_in, {B, C, D, H, W});
  auto grad_target = torch::stable::new_empty(target_in, {B, C, H, W});
  if (grad_attn.numel() == 0 && grad_target.numel() == 0) return {grad_attn, grad_target};
  if (grad_attn.numel() == 0) return {grad_attn, torch::stable::zero_(grad_target)};  // D == 0: nothing flows back
  const auto attn = torch::stable::contiguous(attn_in);
  const auto target = torch::stable::contiguous(target_in);
  const auto grad_out = torch::stable::contiguous(torch::stable::to(grad_out_in, attn.scalar_type()));

  LTNET_DISPATCH_FLOATING(attn.scalar_type(), kOp, [&] {
    geometry_target_volume_backward_impl<scalar_t>(
        grad_out.const_data_ptr<scalar_t>(), attn.const_data_ptr<scalar_t>(), target.const_data_ptr<scalar_t>(),
        {B, C, D, H, W}, left, grad_attn.mutable_data_ptr<scalar_t>(), grad_target.mutable_data_ptr<scalar_t>());
  });
  return {grad_attn, grad_target};
}

}  // namespace ltnet
