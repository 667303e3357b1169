// Scatter-based disparity warp: each source pixel's disparity moves along its row to the other view;
// the largest disparity wins a collision (the nearer surface occludes the farther one).
#include <ATen/ATen.h>
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>

#include <cmath>
#include <cstdint>
#include <limits>
#include <string>
#include <tuple>
#include <vector>

#include "ops.h"

namespace ltnet {
namespace {

constexpr const char* kOp = "forward_warp";
constexpr const char* kBackwardOp = "_forward_warp_backward";

struct WarpMode {
  bool to_left;  // source x lands at x + d (disp is the right view's), else at x - d
  bool nearest;  // target floor(p + 0.5), else floor(p)
};

WarpMode parse_mode(c10::string_view to, c10::string_view rounding) {
  TORCH_CHECK_VALUE(to == "left" || to == "right", kOp, ": to must be \"left\" or \"right\", got \"", std::string(to),
                    "\"");
  TORCH_CHECK_VALUE(rounding == "nearest" || rounding == "floor", kOp,
                    ": rounding must be \"nearest\" or \"floor\", got \"", std::string(rounding), "\"");
  return {to == "left", rounding == "nearest"};
}

void check_disp(const at::Tensor& disp) {
  detail::check_rank(kOp, "disp", disp, 4, "(B, 1, H, W)");
  TORCH_CHECK_VALUE(disp.size(1) == 1, kOp, ": disp must be (B, 1, H, W), got ", detail::shape_string(disp));
  detail::check_floating(kOp, "disp", disp);
  detail::check_cpu(kOp, "disp", disp);
}

// Finds, for one row, the winning source column of every target column (-1 for a hole).
// best and winner hold W + 1 slots: skipped sources go to slot W, so the loop has no branches
// (random disparities made a branchy version mispredict most collisions).
// Positions are computed in acc_t (float32 for bfloat16 input) so that wide images index exactly.
template <typename scalar_t, typename acc_t>
void find_winners(const scalar_t* disp_row, int64_t W, WarpMode mode, acc_t* best, int64_t* winner) {
  for (int64_t t = 0; t <= W; ++t) {
    best[t] = acc_t(-1);  // below every kept disparity (they are >= 0)
    winner[t] = -1;
  }
  const acc_t width = static_cast<acc_t>(W);
  const acc_t largest = std::numeric_limits<acc_t>::max();
  for (int64_t x = 0; x < W; ++x) {
    const acc_t d = static_cast<acc_t>(disp_row[x]);
    acc_t p = mode.to_left ? static_cast<acc_t>(x) + d : static_cast<acc_t>(x) - d;
    if (mode.nearest) p = p + static_cast<acc_t>(0.5);
    const acc_t column = std::floor(p);
    // Negative, NaN and infinite disparities and targets outside [0, W) are skipped; the cast
    // happens only on a value in [0, W], never on NaN or a huge number.
    const bool keep = (d >= 0) & (d <= largest) & (column >= 0) & (column < width);
    const int64_t t = static_cast<int64_t>(keep ? column : width);
    // Strictly larger wins, so the first of equal disparities stays (two sources with one
    // disparity cannot share a target anyway).
    const bool take = keep & (d > best[t]);
    best[t] = take ? d : best[t];
    winner[t] = take ? x : winner[t];
  }
}

// Rows are (b, y) of a contiguous (B, 1, H, W) map. One row per task: every write of a row stays
// in that task, so results do not depend on the thread count. A row costs two passes over W
// (find the winners, write the outputs), hence the grain for 2 W.
template <typename scalar_t>
void forward_warp_impl(const scalar_t* __restrict__ disp_ptr, int64_t rows, int64_t W, WarpMode mode,
                       scalar_t* __restrict__ warped_ptr, scalar_t* __restrict__ valid_ptr) {
  using acc_t = at::opmath_type<scalar_t>;
  at::parallel_for(0, rows, detail::grain_rows(2 * W), [&](int64_t begin, int64_t end) {
    std::vector<acc_t> best(W + 1);
    std::vector<int64_t> winner(W + 1);
    for (int64_t row = begin; row < end; ++row) {
      const int64_t offset = row * W;
      find_winners<scalar_t, acc_t>(disp_ptr + offset, W, mode, best.data(), winner.data());
      for (int64_t t = 0; t < W; ++t) {
        const bool landed = winner[t] >= 0;
        warped_ptr[offset + t] = landed ? disp_ptr[offset + winner[t]] : scalar_t(0);
        valid_ptr[offset + t] = landed ? scalar_t(1) : scalar_t(0);
      }
    }
  });
}

template <typename scalar_t>
void forward_warp_backward_impl(const scalar_t* __restrict__ grad_ptr, const scalar_t* __restrict__ disp_ptr,
                                int64_t rows, int64_t W, WarpMode mode, scalar_t* __restrict__ grad_disp_ptr) {
  using acc_t = at::opmath_type<scalar_t>;
  at::parallel_for(0, rows, detail::grain_rows(2 * W), [&](int64_t begin, int64_t end) {
    std::vector<acc_t> best(W + 1);
    std::vector<int64_t> winner(W + 1), won_target(W);
    for (int64_t row = begin; row < end; ++row) {
      const int64_t offset = row * W;
      find_winners<scalar_t, acc_t>(disp_ptr + offset, W, mode, best.data(), winner.data());
      for (int64_t x = 0; x < W; ++x) won_target[x] = -1;
      for (int64_t t = 0; t < W; ++t) {
        if (winner[t] >= 0) won_target[winner[t]] = t;
      }
      // Gather: a source takes the gradient of the target it won, or 0.
      for (int64_t x = 0; x < W; ++x) {
        grad_disp_ptr[offset + x] = won_target[x] >= 0 ? grad_ptr[offset + won_target[x]] : scalar_t(0);
      }
    }
  });
}

}  // namespace

std::tuple<at::Tensor, at::Tensor> forward_warp(const at::Tensor& disp_in, c10::string_view to,
                                                c10::string_view rounding) {
  check_disp(disp_in);
  const WarpMode mode = parse_mode(to, rounding);
  const int64_t B = disp_in.size(0), H = disp_in.size(2), W = disp_in.size(3);
  auto options = disp_in.options().memory_format(at::MemoryFormat::Contiguous);
  auto warped = at::empty({B, 1, H, W}, options);
  auto valid = at::empty({B, 1, H, W}, options);
  if (warped.numel() == 0) return {warped, valid};
  const auto disp = disp_in.contiguous();

  AT_DISPATCH_FLOATING_TYPES_AND(at::kBFloat16, disp.scalar_type(), kOp, [&] {
    forward_warp_impl<scalar_t>(disp.const_data_ptr<scalar_t>(), B * H, W, mode, warped.mutable_data_ptr<scalar_t>(),
                                valid.mutable_data_ptr<scalar_t>());
  });
  return {warped, valid};
}

at::Tensor forward_warp_backward(const at::Tensor& grad_warped_in, const at::Tensor& disp_in, c10::string_view to,
                                 c10::string_view rounding) {
  check_disp(disp_in);
  const WarpMode mode = parse_mode(to, rounding);
  TORCH_CHECK_VALUE(grad_warped_in.sizes() == disp_in.sizes(), kBackwardOp, ": grad_warped must be ",
                    detail::shape_string(disp_in), ", got ", detail::shape_string(grad_warped_in));
  const int64_t B = disp_in.size(0), H = disp_in.size(2), W = disp_in.size(3);
  auto grad_disp = at::empty({B, 1, H, W}, disp_in.options().memory_format(at::MemoryFormat::Contiguous));
  if (grad_disp.numel() == 0) return grad_disp;
  const auto disp = disp_in.contiguous();
  const auto grad_warped = grad_warped_in.to(disp.scalar_type()).contiguous();

  AT_DISPATCH_FLOATING_TYPES_AND(at::kBFloat16, disp.scalar_type(), kOp, [&] {
    forward_warp_backward_impl<scalar_t>(grad_warped.const_data_ptr<scalar_t>(), disp.const_data_ptr<scalar_t>(), B * H,
                                         W, mode, grad_disp.mutable_data_ptr<scalar_t>());
  });
  return grad_disp;
}

}  // namespace ltnet
