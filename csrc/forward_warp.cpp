// Scatter-based disparity warp: each source pixel's disparity moves along its row to the other view;
// the largest disparity wins a collision (the nearer surface occludes the farther one).
#include <torch/csrc/stable/ops.h>
#include <torch/csrc/stable/tensor.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <limits>
#include <string_view>
#include <tuple>
#include <vector>

#include "ops.h"

namespace ltnet {
namespace {

constexpr const char* kOp = "forward_warp";
constexpr const char* kBackwardOp = "_forward_warp_backward";
constexpr int64_t kMaxWidth = (int64_t(1) << 32) - 1;

struct WarpMode {
  bool to_left;  // source x lands at x + d (disp is the right view's), else at x - d
  bool nearest;  // target floor(p + 0.5), else floor(p)
};

WarpMode parse_mode(std::string_view to, std::string_view rounding) {
  LTNET_CHECK_VALUE(to == "left" || to == "right", kOp, ": to must be \"left\" or \"right\", got \"", to, "\"");
  LTNET_CHECK_VALUE(rounding == "nearest" || rounding == "floor", kOp,
                    ": rounding must be \"nearest\" or \"floor\", got \"", rounding, "\"");
  return {to == "left", rounding == "nearest"};
}

void check_disp(const Tensor& disp) {
  detail::check_rank(kOp, "disp", disp, 4, "(B, 1, H, W)");
  LTNET_CHECK_VALUE(disp.size(1) == 1, kOp, ": disp must be (B, 1, H, W), got ", detail::shape_string(disp));
  // A key holds ~x in 32 bits (make_key): x <= 2^32 - 2 keeps every key nonzero.
  LTNET_CHECK_VALUE(disp.size(3) <= kMaxWidth, kOp, ": disp must be at most ", kMaxWidth, " columns wide (W), got ",
                    detail::shape_string(disp));
  detail::check_floating(kOp, "disp", disp);
  detail::check_cpu(kOp, "disp", disp);
}

// The key of a kept source: its disparity's bits rotated left by one, above ~x. For d >= 0 (and
// -0) the rotated bits order like the values and keep -0 apart from +0, so the winner's value is
// restored bit for bit; ~x makes the first of equal disparities (the smallest x) win, as "strictly
// larger wins" in a scan from x = 0 would. 0 is no key: a hole. double needs 128 bits.
template <typename acc_t>
struct Key;
template <>
struct Key<float> {
  using bits_t = uint32_t;
  using type = uint64_t;
};
template <>
struct Key<double> {
  using bits_t = uint64_t;
  using type = unsigned __int128;
};
template <typename acc_t>
using key_t = typename Key<acc_t>::type;

template <typename acc_t>
inline key_t<acc_t> make_key(acc_t d, int64_t x) {
  using bits_t = typename Key<acc_t>::bits_t;
  constexpr int kBits = 8 * sizeof(bits_t);
  const auto bits = std::bit_cast<bits_t>(d);
  const bits_t order = (bits << 1) | (bits >> (kBits - 1));
  return (static_cast<key_t<acc_t>>(order) << kBits) | static_cast<bits_t>(~x);
}

template <typename acc_t>
inline acc_t key_value(key_t<acc_t> key) {
  using bits_t = typename Key<acc_t>::bits_t;
  constexpr int kBits = 8 * sizeof(bits_t);
  const auto order = static_cast<bits_t>(key >> kBits);
  return std::bit_cast<acc_t>(static_cast<bits_t>((order >> 1) | (order << (kBits - 1))));
}

template <typename acc_t>
inline int64_t key_source(key_t<acc_t> key) {
  return static_cast<int64_t>(static_cast<typename Key<acc_t>::bits_t>(~key));
}

// Row buffers of one task: each source's target column and key, and the best key of every target
// column plus a spare slot W that takes the skipped sources.
template <typename acc_t>
struct RowBuffers {
  explicit RowBuffers(int64_t W) : target(W), keys(W), best(W + 1) {}
  std::vector<int64_t> target;
  std::vector<key_t<acc_t>> keys, best;
};

// Fills best[0, W) with the largest key landing on each target column of one row (0: a hole), in
// two passes: the target and key of every source, with no dependence between columns, so it
// vectorises; then a scatter-max of integers, which compiles to selects (a float compare-and-store
// became branches that random disparities mispredict). Positions are computed in acc_t (float32
// for bfloat16 input) so that wide images index exactly.
template <typename scalar_t, typename acc_t, bool kToLeft, bool kNearest>
void find_winners(const scalar_t* __restrict__ disp_row, int64_t W, int64_t* __restrict__ target,
                  key_t<acc_t>* __restrict__ keys, key_t<acc_t>* __restrict__ best) {
  const acc_t width = static_cast<acc_t>(W);
  const acc_t largest = std::numeric_limits<acc_t>::max();
  for (int64_t x = 0; x < W; ++x) {
    const acc_t d = static_cast<acc_t>(disp_row[x]);
    acc_t p = kToLeft ? static_cast<acc_t>(x) + d : static_cast<acc_t>(x) - d;
    if (kNearest) p = p + static_cast<acc_t>(0.5);
    // Negative, NaN and infinite disparities and targets outside [0, W) are skipped. floor(p) is in
    // [0, W) exactly when p is, and there it equals the truncating cast (std::floor does not
    // vectorise); the cast only ever sees a value in [0, W], never NaN or a huge number.
    const bool keep = (d >= 0) & (d <= largest) & (p >= 0) & (p < width);
    target[x] = static_cast<int64_t>(keep ? p : width);
    keys[x] = keep ? make_key(d, x) : key_t<acc_t>(0);
  }
  for (int64_t t = 0; t <= W; ++t) best[t] = 0;
  for (int64_t x = 0; x < W; ++x) {
    const int64_t t = target[x];
    const key_t<acc_t> key = keys[x], current = best[t];
    best[t] = key > current ? key : current;
  }
}

template <typename scalar_t, typename acc_t>
void find_winners(const scalar_t* disp_row, int64_t W, WarpMode mode, RowBuffers<acc_t>& buffers) {
  auto* target = buffers.target.data();
  auto* keys = buffers.keys.data();
  auto* best = buffers.best.data();
  if (mode.to_left) {
    if (mode.nearest) return find_winners<scalar_t, acc_t, true, true>(disp_row, W, target, keys, best);
    return find_winners<scalar_t, acc_t, true, false>(disp_row, W, target, keys, best);
  }
  if (mode.nearest) return find_winners<scalar_t, acc_t, false, true>(disp_row, W, target, keys, best);
  return find_winners<scalar_t, acc_t, false, false>(disp_row, W, target, keys, best);
}

// Rows are (b, y) of a contiguous (B, 1, H, W) map. One row per task: every write of a row stays
// in that task, so results do not depend on the thread count. The grain counts two passes over W
// per row (as before the key formulation; the passes got cheaper, the split did not need to move).
template <typename scalar_t>
void forward_warp_impl(const scalar_t* __restrict__ disp_ptr, int64_t rows, int64_t W, WarpMode mode,
                       scalar_t* __restrict__ warped_ptr, scalar_t* __restrict__ valid_ptr) {
  using acc_t = detail::opmath_t<scalar_t>;
  torch::stable::parallel_for(0, rows, detail::grain_rows(2 * W), [&](int64_t begin, int64_t end) {
    RowBuffers<acc_t> buffers(W);
    for (int64_t row = begin; row < end; ++row) {
      const int64_t offset = row * W;
      find_winners<scalar_t, acc_t>(disp_ptr + offset, W, mode, buffers);
      const key_t<acc_t>* __restrict__ best = buffers.best.data();
      scalar_t* __restrict__ warped = warped_ptr + offset;
      scalar_t* __restrict__ valid = valid_ptr + offset;
      // A hole's key 0 decodes to +0, so warped needs no select.
      for (int64_t t = 0; t < W; ++t) {
        warped[t] = static_cast<scalar_t>(key_value<acc_t>(best[t]));
        valid[t] = best[t] != 0 ? scalar_t(1) : scalar_t(0);
      }
    }
  });
}

template <typename scalar_t>
void forward_warp_backward_impl(const scalar_t* __restrict__ grad_ptr, const scalar_t* __restrict__ disp_ptr,
                                int64_t rows, int64_t W, WarpMode mode, scalar_t* __restrict__ grad_disp_ptr) {
  using acc_t = detail::opmath_t<scalar_t>;
  torch::stable::parallel_for(0, rows, detail::grain_rows(2 * W), [&](int64_t begin, int64_t end) {
    RowBuffers<acc_t> buffers(W);
    std::vector<scalar_t> grad_row(W + 1);
    for (int64_t row = begin; row < end; ++row) {
      const int64_t offset = row * W;
      find_winners<scalar_t, acc_t>(disp_ptr + offset, W, mode, buffers);
      // A source wins at most one target, so each source is written once; holes write slot W.
      std::fill(grad_row.begin(), grad_row.end(), scalar_t(0));
      for (int64_t t = 0; t < W; ++t) {
        const key_t<acc_t> key = buffers.best[t];
        grad_row[key != 0 ? key_source<acc_t>(key) : W] = grad_ptr[offset + t];
      }
      std::copy(grad_row.begin(), grad_row.begin() + W, grad_disp_ptr + offset);
    }
  });
}

}  // namespace

std::tuple<Tensor, Tensor> forward_warp(const Tensor& disp_in, std::string_view to, std::string_view rounding) {
  check_disp(disp_in);
  const WarpMode mode = parse_mode(to, rounding);
  const int64_t B = disp_in.size(0), H = disp_in.size(2), W = disp_in.size(3);
  auto warped = torch::stable::new_empty(disp_in, {B, 1, H, W});
  auto valid = torch::stable::new_empty(disp_in, {B, 1, H, W});
  if (warped.numel() == 0) return {warped, valid};
  const auto disp = torch::stable::contiguous(disp_in);

  LTNET_DISPATCH_FLOATING(disp.scalar_type(), kOp, [&] {
    forward_warp_impl<scalar_t>(disp.const_data_ptr<scalar_t>(), B * H, W, mode, warped.mutable_data_ptr<scalar_t>(),
                                valid.mutable_data_ptr<scalar_t>());
  });
  return {warped, valid};
}

Tensor forward_warp_backward(const Tensor& grad_warped_in, const Tensor& disp_in, std::string_view to,
                             std::string_view rounding) {
  check_disp(disp_in);
  const WarpMode mode = parse_mode(to, rounding);
  LTNET_CHECK_VALUE(grad_warped_in.sizes() == disp_in.sizes(), kBackwardOp, ": grad_warped must be ",
                    detail::shape_string(disp_in), ", got ", detail::shape_string(grad_warped_in));
  const int64_t B = disp_in.size(0), H = disp_in.size(2), W = disp_in.size(3);
  auto grad_disp = torch::stable::new_empty(disp_in, {B, 1, H, W});
  if (grad_disp.numel() == 0) return grad_disp;
  const auto disp = torch::stable::contiguous(disp_in);
  const auto grad_warped = torch::stable::contiguous(torch::stable::to(grad_warped_in, disp.scalar_type()));

  LTNET_DISPATCH_FLOATING(disp.scalar_type(), kOp, [&] {
    forward_warp_backward_impl<scalar_t>(grad_warped.const_data_ptr<scalar_t>(), disp.const_data_ptr<scalar_t>(), B * H,
                                         W, mode, grad_disp.mutable_data_ptr<scalar_t>());
  });
  return grad_disp;
}

}  // namespace ltnet
