// Top-k soft-argmin regression: per pixel, a softmax over the k largest costs, weighted by bin index.
#include <torch/csrc/stable/ops.h>
#include <torch/csrc/stable/tensor.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "ops.h"

namespace ltnet {
namespace {

constexpr const char* kOp = "topk_soft_argmin";
constexpr const char* kBackwardOp = "_topk_soft_argmin_backward";

// NaN ranks above every number (as torch.argmax does), and the first of equals stays ahead:
// scanning bins in order and inserting only on "strictly greater" keeps the lower index first.
template <typename acc_t>
inline bool ranks_above(acc_t a, acc_t b) {
  if (std::isnan(a)) return !std::isnan(b);
  return a > b;
}

// Keeps the k best (value, bin) pairs of one pixel in descending order.
template <typename acc_t>
inline void insert_candidate(acc_t* values, int64_t* bins, int64_t& count, int64_t k, acc_t value, int64_t bin) {
  if (count == k && !ranks_above(value, values[k - 1])) return;
  int64_t pos = count < k ? count++ : k - 1;
  while (pos > 0 && ranks_above(value, values[pos - 1])) {
    values[pos] = values[pos - 1];
    bins[pos] = bins[pos - 1];
    --pos;
  }
  values[pos] = value;
  bins[pos] = bin;
}

// k = 2, LTNet's setting: the two best bins of every pixel of a row, tracked in four arrays of W
// (a Top2 row) with selects instead of branches, so the loops over x vectorise (the restrict
// pointers let the compiler keep the selects; without them it cannot, and it branched).
// Same ranking as insert_candidate. Bins are held as acc_t, so the loops have one element width;
// top2_bins_exact says when every bin is exact in acc_t (D <= 2^24 for float32 and bfloat16).
template <typename acc_t>
struct Top2 {
  acc_t* __restrict__ first;
  acc_t* __restrict__ second;
  acc_t* __restrict__ first_bin;
  acc_t* __restrict__ second_bin;
};

template <typename acc_t>
bool top2_bins_exact(int64_t D) {
  return D <= (int64_t(1) << std::numeric_limits<acc_t>::digits);
}

template <typename acc_t>
Top2<acc_t> top2_in(acc_t* scratch, int64_t W) {
  return {scratch, scratch + W, scratch + 2 * W, scratch + 3 * W};
}

template <typename scalar_t, typename acc_t>
void select_row_top2(const scalar_t* __restrict__ cost_row, int64_t D, int64_t plane, int64_t W, Top2<acc_t> top) {
  const scalar_t* __restrict__ row0 = cost_row;
  const scalar_t* __restrict__ row1 = cost_row + plane;
  for (int64_t x = 0; x < W; ++x) {
    const acc_t a = static_cast<acc_t>(row0[x]), b = static_cast<acc_t>(row1[x]);
    const bool swap = (b > a) | ((b != b) & (a == a));  // ranks_above(b, a), NaN-aware
    top.first[x] = swap ? b : a;
    top.second[x] = swap ? a : b;
    top.first_bin[x] = swap ? acc_t(1) : acc_t(0);
    top.second_bin[x] = swap ? acc_t(0) : acc_t(1);
  }
  for (int64_t d = 2; d < D; ++d) {
    const scalar_t* __restrict__ row = cost_row + d * plane;
    const acc_t bin = static_cast<acc_t>(d);
    for (int64_t x = 0; x < W; ++x) {
      // Every load before the selects: a load inside a select's arm made the loop branch.
      const acc_t v = static_cast<acc_t>(row[x]);
      const acc_t first = top.first[x], second = top.second[x];
      const acc_t first_bin = top.first_bin[x], second_bin = top.second_bin[x];
      const bool v_is_nan = v != v;
      const bool above_first = (v > first) | (v_is_nan & (first == first));
      const bool above_second = (v > second) | (v_is_nan & (second == second));
      const acc_t kept_second = above_second ? v : second;
      const acc_t kept_second_bin = above_second ? bin : second_bin;
      top.second[x] = above_first ? first : kept_second;
      top.second_bin[x] = above_first ? first_bin : kept_second_bin;
      top.first[x] = above_first ? v : first;
      top.first_bin[x] = above_first ? bin : first_bin;
    }
  }
}

// Softmax of the two selected costs of pixel x, computed as soft_argmin does for k = 2: weights
// exp(v_j - v_0) / total, where exp(v_0 - v_0) is 1 + (v_0 - v_0) (1, or NaN for an infinite or
// NaN v_0, as the softmax of the contract gives). Returns p_first, p_second and the output.
template <typename acc_t>
struct Top2Pixel {
  acc_t p_first, p_second, out;
};

template <typename acc_t>
inline Top2Pixel<acc_t> top2_pixel(const Top2<acc_t>& top, int64_t x) {
  const acc_t first = top.first[x];
  const acc_t e_first = acc_t(1) + (first - first), e_second = std::exp(top.second[x] - first);
  const acc_t total = e_first + e_second;
  const acc_t p_first = e_first / total, p_second = e_second / total;
  return {p_first, p_second, p_first * top.first_bin[x] + p_second * top.second_bin[x]};
}

// For one row (b, y): fills values/bins (W x k, descending per pixel) from cost[b, :, y, :].
// Any k; k = 2 takes select_row_top2 where its bins are exact (top2_bins_exact).
template <typename scalar_t, typename acc_t>
void select_row(const scalar_t* cost_row, int64_t D, int64_t plane, int64_t W, int64_t k, acc_t* values, int64_t* bins,
                int64_t* counts) {
  for (int64_t x = 0; x < W; ++x) counts[x] = 0;
  for (int64_t d = 0; d < D; ++d) {
    const scalar_t* row = cost_row + d * plane;  // bins outer, pixels inner: contiguous reads
    for (int64_t x = 0; x < W; ++x) {
      insert_candidate<acc_t>(values + x * k, bins + x * k, counts[x], k, static_cast<acc_t>(row[x]), d);
    }
  }
}

// Softmax weights of one pixel's selected values (descending, so values[0] is the maximum).
template <typename acc_t>
inline acc_t soft_argmin(const acc_t* values, const int64_t* bins, int64_t k, acc_t* probs) {
  acc_t total = 0;
  for (int64_t j = 0; j < k; ++j) {
    probs[j] = std::exp(values[j] - values[0]);
    total += probs[j];
  }
  acc_t out = 0;
  for (int64_t j = 0; j < k; ++j) {
    probs[j] /= total;
    out += probs[j] * static_cast<acc_t>(bins[j]);
  }
  return out;
}

void check_arguments(const Tensor& cost, int64_t k) {
  detail::check_rank(kOp, "cost", cost, 4, "(B, D, H, W)");
  detail::check_floating(kOp, "cost", cost);
  detail::check_cpu(kOp, "cost", cost);
  LTNET_CHECK_VALUE(k >= 1 && k <= cost.size(1), kOp, ": k must be in [1, D] = [1, ", cost.size(1), "], got ", k);
}

// Sizes of one call: cost (B, D, H, W), out (B, 1, H, W).
struct Sizes {
  int64_t B, D, H, W;
};

// Row buffers of one task: the Top2 arrays (top2), else k candidates (value, bin) per pixel.
template <typename acc_t>
struct RowBuffers {
  RowBuffers(int64_t W, int64_t k, bool top2)
      : scratch(top2 ? 4 * W : 0),
        values(top2 ? 0 : W * k),
        probs(top2 ? 0 : k),
        bins(top2 ? 0 : W * k),
        counts(top2 ? 0 : W) {}
  std::vector<acc_t> scratch, values, probs;
  std::vector<int64_t> bins, counts;
};

template <typename scalar_t>
void topk_soft_argmin_impl(const scalar_t* __restrict__ cost_ptr, const Sizes& s, int64_t k,
                           scalar_t* __restrict__ out_ptr) {
  using acc_t = detail::opmath_t<scalar_t>;
  const int64_t D = s.D, H = s.H, W = s.W;
  const bool top2 = k == 2 && top2_bins_exact<acc_t>(D);
  torch::stable::parallel_for(0, s.B * H, detail::grain_rows(W * D), [&](int64_t begin, int64_t end) {
    RowBuffers<acc_t> buffers(W, k, top2);
    for (int64_t row = begin; row < end; ++row) {
      const int64_t b = row / H, y = row % H;
      const scalar_t* cost_row = cost_ptr + (b * D * H + y) * W;
      scalar_t* out = out_ptr + row * W;
      if (top2) {
        const Top2<acc_t> top = top2_in(buffers.scratch.data(), W);
        select_row_top2<scalar_t, acc_t>(cost_row, D, H * W, W, top);
        for (int64_t x = 0; x < W; ++x) out[x] = static_cast<scalar_t>(top2_pixel(top, x).out);
        continue;
      }
      select_row<scalar_t, acc_t>(cost_row, D, H * W, W, k, buffers.values.data(), buffers.bins.data(),
                                  buffers.counts.data());
      for (int64_t x = 0; x < W; ++x) {
        out[x] = static_cast<scalar_t>(
            soft_argmin<acc_t>(buffers.values.data() + x * k, buffers.bins.data() + x * k, k, buffers.probs.data()));
      }
    }
  });
}

// Each task zeroes and fills the D planes of its own rows, so the gradient tensor can start
// uninitialised (no separate zero fill of the whole volume, no pass over memory that is cold).
template <typename scalar_t>
void topk_soft_argmin_backward_impl(const scalar_t* __restrict__ grad_ptr, const scalar_t* __restrict__ cost_ptr,
                                    const Sizes& s, int64_t k, scalar_t* __restrict__ grad_cost_ptr) {
  using acc_t = detail::opmath_t<scalar_t>;
  const int64_t D = s.D, H = s.H, W = s.W;
  const bool top2 = k == 2 && top2_bins_exact<acc_t>(D);
  torch::stable::parallel_for(0, s.B * H, detail::grain_rows(W * D), [&](int64_t begin, int64_t end) {
    RowBuffers<acc_t> buffers(W, k, top2);
    for (int64_t row = begin; row < end; ++row) {
      const int64_t b = row / H, y = row % H;
      const int64_t row_offset = (b * D * H + y) * W;
      const scalar_t* grad = grad_ptr + row * W;
      if (top2) {
        const Top2<acc_t> top = top2_in(buffers.scratch.data(), W);
        select_row_top2<scalar_t, acc_t>(cost_ptr + row_offset, D, H * W, W, top);
        // The row's D planes zeroed (cache-hot, one task per row), then d out / d cost[i_j] =
        // p_j (i_j - out) written at the two selected bins of each pixel. A per-plane select
        // instead of zero + scatter was 3x slower.
        for (int64_t d = 0; d < D; ++d) std::fill_n(grad_cost_ptr + row_offset + d * H * W, W, scalar_t(0));
        for (int64_t x = 0; x < W; ++x) {
          const Top2Pixel<acc_t> p = top2_pixel(top, x);
          const acc_t g = static_cast<acc_t>(grad[x]);
          const auto first_bin = static_cast<int64_t>(top.first_bin[x]);
          const auto second_bin = static_cast<int64_t>(top.second_bin[x]);
          grad_cost_ptr[row_offset + first_bin * H * W + x] =
              static_cast<scalar_t>(g * p.p_first * (top.first_bin[x] - p.out));
          grad_cost_ptr[row_offset + second_bin * H * W + x] =
              static_cast<scalar_t>(g * p.p_second * (top.second_bin[x] - p.out));
        }
        continue;
      }
      select_row<scalar_t, acc_t>(cost_ptr + row_offset, D, H * W, W, k, buffers.values.data(), buffers.bins.data(),
                                  buffers.counts.data());
      for (int64_t d = 0; d < D; ++d) {
        std::fill_n(grad_cost_ptr + row_offset + d * H * W, W, scalar_t(0));
      }
      for (int64_t x = 0; x < W; ++x) {
        const int64_t* pixel_bins = buffers.bins.data() + x * k;
        const acc_t out = soft_argmin<acc_t>(buffers.values.data() + x * k, pixel_bins, k, buffers.probs.data());
        const acc_t g = static_cast<acc_t>(grad[x]);
        // d out / d cost[i_j] = p_j (i_j - out); each pixel owns its own bins, so no races.
        for (int64_t j = 0; j < k; ++j) {
          grad_cost_ptr[row_offset + pixel_bins[j] * H * W + x] =
              static_cast<scalar_t>(g * buffers.probs[j] * (static_cast<acc_t>(pixel_bins[j]) - out));
        }
      }
    }
  });
}

}  // namespace

Tensor topk_soft_argmin(const Tensor& cost_in, int64_t k) {
  check_arguments(cost_in, k);
  const int64_t B = cost_in.size(0), D = cost_in.size(1), H = cost_in.size(2), W = cost_in.size(3);
  auto out = torch::stable::new_empty(cost_in, {B, 1, H, W});
  if (out.numel() == 0) return out;
  const auto cost = torch::stable::contiguous(cost_in);

  LTNET_DISPATCH_FLOATING(cost.scalar_type(), kOp, [&] {
    topk_soft_argmin_impl<scalar_t>(cost.const_data_ptr<scalar_t>(), {B, D, H, W}, k, out.mutable_data_ptr<scalar_t>());
  });
  return out;
}

Tensor topk_soft_argmin_backward(const Tensor& grad_out_in, const Tensor& cost_in, int64_t k) {
  check_arguments(cost_in, k);
  const int64_t B = cost_in.size(0), D = cost_in.size(1), H = cost_in.size(2), W = cost_in.size(3);
  LTNET_CHECK_VALUE(grad_out_in.dim() == 4 && grad_out_in.size(0) == B && grad_out_in.size(1) == 1 &&
                        grad_out_in.size(2) == H && grad_out_in.size(3) == W,
                    kBackwardOp, ": grad_out must be (", B, ", 1, ", H, ", ", W, "), got ",
                    detail::shape_string(grad_out_in));
  auto grad_cost = torch::stable::new_empty(cost_in, {B, D, H, W});
  if (grad_cost.numel() == 0) return grad_cost;
  const auto cost = torch::stable::contiguous(cost_in);
  const auto grad_out = torch::stable::contiguous(torch::stable::to(grad_out_in, cost.scalar_type()));

  LTNET_DISPATCH_FLOATING(cost.scalar_type(), kOp, [&] {
    topk_soft_argmin_backward_impl<scalar_t>(grad_out.const_data_ptr<scalar_t>(), cost.const_data_ptr<scalar_t>(),
                                             {B, D, H, W}, k, grad_cost.mutable_data_ptr<scalar_t>());
  });
  return grad_cost;
}

}  // namespace ltnet
