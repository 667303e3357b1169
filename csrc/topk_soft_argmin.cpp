// Top-k soft-argmin regression: per pixel, a softmax over the k largest costs, weighted by bin index.
#include <ATen/ATen.h>
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>

#include <cmath>
#include <cstdint>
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

// k = 2, LTNet's setting: the two best bins of every pixel of a row tracked in flat arrays with
// selects instead of branches, so the loop over x vectorises. Same ranking as insert_candidate.
template <typename scalar_t, typename acc_t>
void select_row_top2(const scalar_t* cost_row, int64_t D, int64_t plane, int64_t W, acc_t* values, int64_t* bins,
                     acc_t* first, acc_t* second, acc_t* first_bin, acc_t* second_bin) {
  for (int64_t x = 0; x < W; ++x) {
    const acc_t a = static_cast<acc_t>(cost_row[x]), b = static_cast<acc_t>(cost_row[plane + x]);
    const bool swap = (b > a) | ((b != b) & (a == a));  // ranks_above(b, a), NaN-aware
    first[x] = swap ? b : a;
    second[x] = swap ? a : b;
    first_bin[x] = swap ? acc_t(1) : acc_t(0);
    second_bin[x] = swap ? acc_t(0) : acc_t(1);
  }
  for (int64_t d = 2; d < D; ++d) {
    const scalar_t* row = cost_row + d * plane;
    const acc_t bin = static_cast<acc_t>(d);
    for (int64_t x = 0; x < W; ++x) {
      const acc_t v = static_cast<acc_t>(row[x]);
      const bool v_is_nan = v != v;
      const bool above_first = (v > first[x]) | (v_is_nan & (first[x] == first[x]));
      const bool above_second = (v > second[x]) | (v_is_nan & (second[x] == second[x]));
      second[x] = above_first ? first[x] : (above_second ? v : second[x]);
      second_bin[x] = above_first ? first_bin[x] : (above_second ? bin : second_bin[x]);
      first[x] = above_first ? v : first[x];
      first_bin[x] = above_first ? bin : first_bin[x];
    }
  }
  for (int64_t x = 0; x < W; ++x) {
    values[2 * x] = first[x];
    values[2 * x + 1] = second[x];
    bins[2 * x] = static_cast<int64_t>(first_bin[x]);
    bins[2 * x + 1] = static_cast<int64_t>(second_bin[x]);
  }
}

// For one row (b, y): fills values/bins (W x k, descending per pixel) from cost[b, :, y, :].
template <typename scalar_t, typename acc_t>
void select_row(const scalar_t* cost_row, int64_t D, int64_t plane, int64_t W, int64_t k, acc_t* values, int64_t* bins,
                int64_t* counts, acc_t* scratch) {
  if (k == 2) {
    select_row_top2<scalar_t, acc_t>(cost_row, D, plane, W, values, bins, scratch, scratch + W, scratch + 2 * W,
                                     scratch + 3 * W);
    return;
  }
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

void check_arguments(const at::Tensor& cost, int64_t k) {
  detail::check_rank(kOp, "cost", cost, 4, "(B, D, H, W)");
  detail::check_floating(kOp, "cost", cost);
  detail::check_cpu(kOp, "cost", cost);
  TORCH_CHECK_VALUE(k >= 1 && k <= cost.size(1), kOp, ": k must be in [1, D] = [1, ", cost.size(1), "], got ", k);
}

// Sizes of one call: cost (B, D, H, W), out (B, 1, H, W).
struct Sizes {
  int64_t B, D, H, W;
};

template <typename scalar_t>
void topk_soft_argmin_impl(const scalar_t* __restrict__ cost_ptr, const Sizes& s, int64_t k,
                           scalar_t* __restrict__ out_ptr) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t D = s.D, H = s.H, W = s.W;
  at::parallel_for(0, s.B * H, detail::grain_rows(W * D), [&](int64_t begin, int64_t end) {
    std::vector<acc_t> values(W * k), probs(k), scratch(4 * W);
    std::vector<int64_t> bins(W * k), counts(W);
    for (int64_t row = begin; row < end; ++row) {
      const int64_t b = row / H, y = row % H;
      select_row<scalar_t, acc_t>(cost_ptr + (b * D * H + y) * W, D, H * W, W, k, values.data(), bins.data(),
                                  counts.data(), scratch.data());
      for (int64_t x = 0; x < W; ++x) {
        out_ptr[row * W + x] =
            static_cast<scalar_t>(soft_argmin<acc_t>(values.data() + x * k, bins.data() + x * k, k, probs.data()));
      }
    }
  });
}

template <typename scalar_t>
void topk_soft_argmin_backward_impl(const scalar_t* __restrict__ grad_ptr, const scalar_t* __restrict__ cost_ptr,
                                    const Sizes& s, int64_t k, scalar_t* __restrict__ grad_cost_ptr) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t D = s.D, H = s.H, W = s.W;
  at::parallel_for(0, s.B * H, detail::grain_rows(W * D), [&](int64_t begin, int64_t end) {
    std::vector<acc_t> values(W * k), probs(k), scratch(4 * W);
    std::vector<int64_t> bins(W * k), counts(W);
    for (int64_t row = begin; row < end; ++row) {
      const int64_t b = row / H, y = row % H;
      const int64_t row_offset = (b * D * H + y) * W;
      select_row<scalar_t, acc_t>(cost_ptr + row_offset, D, H * W, W, k, values.data(), bins.data(), counts.data(),
                                  scratch.data());
      for (int64_t x = 0; x < W; ++x) {
        const int64_t* pixel_bins = bins.data() + x * k;
        const acc_t out = soft_argmin<acc_t>(values.data() + x * k, pixel_bins, k, probs.data());
        const acc_t grad = static_cast<acc_t>(grad_ptr[row * W + x]);
        // d out / d cost[i_j] = p_j (i_j - out); each pixel owns its own bins, so no races.
        for (int64_t j = 0; j < k; ++j) {
          grad_cost_ptr[row_offset + pixel_bins[j] * H * W + x] =
              static_cast<scalar_t>(grad * probs[j] * (static_cast<acc_t>(pixel_bins[j]) - out));
        }
      }
    }
  });
}

}  // namespace

at::Tensor topk_soft_argmin(const at::Tensor& cost_in, int64_t k) {
  check_arguments(cost_in, k);
  const int64_t B = cost_in.size(0), D = cost_in.size(1), H = cost_in.size(2), W = cost_in.size(3);
  auto out = at::empty({B, 1, H, W}, cost_in.options().memory_format(at::MemoryFormat::Contiguous));
  if (out.numel() == 0) return out;
  const auto cost = cost_in.contiguous();

  AT_DISPATCH_FLOATING_TYPES_AND(at::kBFloat16, cost.scalar_type(), kOp, [&] {
    topk_soft_argmin_impl<scalar_t>(cost.const_data_ptr<scalar_t>(), {B, D, H, W}, k, out.mutable_data_ptr<scalar_t>());
  });
  return out;
}

at::Tensor topk_soft_argmin_backward(const at::Tensor& grad_out_in, const at::Tensor& cost_in, int64_t k) {
  check_arguments(cost_in, k);
  const int64_t B = cost_in.size(0), D = cost_in.size(1), H = cost_in.size(2), W = cost_in.size(3);
  TORCH_CHECK_VALUE(grad_out_in.dim() == 4 && grad_out_in.size(0) == B && grad_out_in.size(1) == 1 &&
                        grad_out_in.size(2) == H && grad_out_in.size(3) == W,
                    kBackwardOp, ": grad_out must be (", B, ", 1, ", H, ", ", W, "), got ",
                    detail::shape_string(grad_out_in));
  auto grad_cost = at::zeros({B, D, H, W}, cost_in.options().memory_format(at::MemoryFormat::Contiguous));
  if (grad_cost.numel() == 0) return grad_cost;
  const auto cost = cost_in.contiguous();
  const auto grad_out = grad_out_in.to(cost.scalar_type()).contiguous();

  AT_DISPATCH_FLOATING_TYPES_AND(at::kBFloat16, cost.scalar_type(), kOp, [&] {
    topk_soft_argmin_backward_impl<scalar_t>(grad_out.const_data_ptr<scalar_t>(), cost.const_data_ptr<scalar_t>(),
                                             {B, D, H, W}, k, grad_cost.mutable_data_ptr<scalar_t>());
  });
  return grad_cost;
}

}  // namespace ltnet
