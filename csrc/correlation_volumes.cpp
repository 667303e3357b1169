// Cosine correlation volumes of the left and right features, indexed from each view.
// c(d, y, x) = mean_c n(L)[c, y, x] * n(R)[c, y, x - d] with n(v) = v / (||v||_2 + eps);
// corr_left[d, x] = c(d, x) for x >= d, corr_right[d, x] = c(d, x + d) for x + d < W, else 0.
#include <torch/csrc/stable/ops.h>
#include <torch/csrc/stable/tensor.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <tuple>
#include <vector>

#include "ops.h"

namespace ltnet {
namespace {

constexpr const char* kOp = "correlation_volumes";
constexpr const char* kBackwardOp = "_correlation_volumes_backward";
constexpr double kNormEps = 1e-5;  // the published model's v / (||v|| + 1e-5)

void check_arguments(const Tensor& left, const Tensor& right, int64_t max_disp) {
  detail::check_rank(kOp, "feat_left", left, 4, "(B, C, H, W)");
  detail::check_rank(kOp, "feat_right", right, 4, "(B, C, H, W)");
  LTNET_CHECK_VALUE(left.sizes() == right.sizes(), kOp, ": feat_right must have the shape of feat_left ",
                    detail::shape_string(left), ", got ", detail::shape_string(right));
  detail::check_floating(kOp, "feat_left", left);
  LTNET_CHECK_TYPE(right.scalar_type() == left.scalar_type(), kOp, ": feat_right must have the dtype of feat_left (",
                   left.scalar_type(), "), got ", right.scalar_type());
  detail::check_cpu(kOp, "feat_left", left);
  detail::check_cpu(kOp, "feat_right", right);
  LTNET_CHECK_VALUE(max_disp >= 1 && max_disp <= left.size(3), kOp, ": max_disp must be in [1, W] = [1, ", left.size(3),
                    "], got ", max_disp);
}

// Sizes of one call: features (B, C, H, W), volumes (B, 1, D, H, W).
struct Sizes {
  int64_t B, C, H, W, D;
};

Sizes sizes_of(const Tensor& feat, int64_t max_disp) {
  return {feat.size(0), feat.size(1), feat.size(2), feat.size(3), max_disp};
}

// Normalises one feature row (b, y) into unit[c * W + x] (channels first, so the loops over x
// vectorise) and its norms into norm[x]. Reads any strides: non-contiguous or channels-last input
// needs no copy. squares is W values of scratch, owned by the caller so that no row allocates.
template <typename scalar_t, typename acc_t>
void normalise_row(const scalar_t* feat, const std::array<int64_t, 4>& strides, int64_t b, int64_t y, int64_t C,
                   int64_t W, acc_t* __restrict__ unit, acc_t* __restrict__ norm, acc_t* __restrict__ squares) {
  const int64_t sC = strides[1], sW = strides[3];
  const scalar_t* base = feat + b * strides[0] + y * strides[2];
  // The norm is taken of v / max|v| and scaled back, so |v| up to the dtype's maximum does not
  // overflow when squared (norm[] holds the scale first, then the norm).
  for (int64_t x = 0; x < W; ++x) norm[x] = 0;
  for (int64_t c = 0; c < C; ++c) {
    acc_t* u = unit + c * W;
    const scalar_t* v = base + c * sC;
    for (int64_t x = 0; x < W; ++x) {
      u[x] = static_cast<acc_t>(v[x * sW]);
      norm[x] = std::max(norm[x], std::abs(u[x]));
    }
  }
  for (int64_t x = 0; x < W; ++x) squares[x] = 0;
  for (int64_t c = 0; c < C; ++c) {
    const acc_t* u = unit + c * W;
    for (int64_t x = 0; x < W; ++x) {
      const acc_t scaled = norm[x] > 0 ? u[x] / norm[x] : acc_t(0);
      squares[x] += scaled * scaled;
    }
  }
  for (int64_t x = 0; x < W; ++x) norm[x] = norm[x] * std::sqrt(squares[x]);
  for (int64_t c = 0; c < C; ++c) {
    acc_t* u = unit + c * W;
    for (int64_t x = 0; x < W; ++x) u[x] /= norm[x] + static_cast<acc_t>(kNormEps);
  }
}

template <typename scalar_t>
void correlation_volumes_impl(const Tensor& feat_left, const Tensor& feat_right, const Sizes& s,
                              scalar_t* __restrict__ left_out, scalar_t* __restrict__ right_out) {
  using acc_t = detail::opmath_t<scalar_t>;
  const int64_t C = s.C, H = s.H, W = s.W, D = s.D;
  const scalar_t* feat_left_ptr = feat_left.const_data_ptr<scalar_t>();
  const scalar_t* feat_right_ptr = feat_right.const_data_ptr<scalar_t>();
  const auto left_strides = detail::strides4(feat_left), right_strides = detail::strides4(feat_right);
  // C = 0 gives 0 * inf = NaN inside the image (a mean over no channels, as torch's mean) and 0 outside.
  const acc_t inv_channels = acc_t(1) / static_cast<acc_t>(C);
  torch::stable::parallel_for(0, s.B * H, detail::grain_rows(W * D * C), [&](int64_t begin, int64_t end) {
    std::vector<acc_t> unit_left(C * W), unit_right(C * W), norms(W), sum(W);
    for (int64_t row = begin; row < end; ++row) {
      const int64_t b = row / H, y = row % H;
      // sum is free until the loop over d, so it is the norms' scratch.
      normalise_row(feat_left_ptr, left_strides, b, y, C, W, unit_left.data(), norms.data(), sum.data());
      normalise_row(feat_right_ptr, right_strides, b, y, C, W, unit_right.data(), norms.data(), sum.data());
      for (int64_t d = 0; d < D; ++d) {
        // sum[x] = sum_c n(L)[c, x] n(R)[c, x - d], accumulated channel by channel over contiguous x.
        acc_t* __restrict__ acc = sum.data();
        for (int64_t x = d; x < W; ++x) acc[x] = 0;
        for (int64_t c = 0; c < C; ++c) {
          const acc_t* __restrict__ ul = unit_left.data() + c * W;
          const acc_t* __restrict__ ur = unit_right.data() + c * W;
          for (int64_t x = d; x < W; ++x) acc[x] += ul[x] * ur[x - d];
        }
        scalar_t* out_left = left_out + ((b * D + d) * H + y) * W;
        scalar_t* out_right = right_out + ((b * D + d) * H + y) * W;
        for (int64_t x = 0; x < d; ++x) out_left[x] = scalar_t(0);
        for (int64_t x = W - d; x < W; ++x) out_right[x] = scalar_t(0);
        for (int64_t x = d; x < W; ++x) {
          const scalar_t value = static_cast<scalar_t>(acc[x] * inv_channels);
          out_left[x] = value;
          out_right[x - d] = value;
        }
      }
    }
  });
}

// Through n = v / (r + eps) for one feature row: dv = g / (r + eps) - v (g . v) / (r (r + eps)^2),
// and with v = n (r + eps) the last term is n (g . n) / r; it is 0 at r = 0 (as torch's norm gives).
// unit, g_unit: (C, W) row buffers; norms: (W); out: the row (b, :, y, :) of a contiguous
// (B, C, H, W) gradient, channel stride plane = H W; projection: W values of scratch.
template <typename scalar_t, typename acc_t>
void unit_backward_row(const acc_t* __restrict__ unit, const acc_t* __restrict__ norms,
                       const acc_t* __restrict__ g_unit, int64_t C, int64_t W, int64_t plane,
                       acc_t* __restrict__ projection, scalar_t* __restrict__ out) {
  const acc_t eps = static_cast<acc_t>(kNormEps);
  for (int64_t x = 0; x < W; ++x) projection[x] = 0;
  for (int64_t c = 0; c < C; ++c) {
    for (int64_t x = 0; x < W; ++x) projection[x] += g_unit[c * W + x] * unit[c * W + x];
  }
  for (int64_t x = 0; x < W; ++x) projection[x] = norms[x] > 0 ? projection[x] / norms[x] : acc_t(0);
  for (int64_t c = 0; c < C; ++c) {
    for (int64_t x = 0; x < W; ++x) {
      out[c * plane + x] =
          static_cast<scalar_t>(g_unit[c * W + x] / (norms[x] + eps) - unit[c * W + x] * projection[x]);
    }
  }
}

template <typename scalar_t>
void correlation_volumes_backward_impl(const Tensor& feat_left, const Tensor& feat_right,
                                       const scalar_t* __restrict__ gl_ptr, const scalar_t* __restrict__ gr_ptr,
                                       const Sizes& s, scalar_t* __restrict__ out_left_ptr,
                                       scalar_t* __restrict__ out_right_ptr) {
  using acc_t = detail::opmath_t<scalar_t>;
  const int64_t C = s.C, H = s.H, W = s.W, D = s.D;
  const scalar_t* feat_left_ptr = feat_left.const_data_ptr<scalar_t>();
  const scalar_t* feat_right_ptr = feat_right.const_data_ptr<scalar_t>();
  const auto left_strides = detail::strides4(feat_left), right_strides = detail::strides4(feat_right);
  const acc_t inv_channels = acc_t(1) / static_cast<acc_t>(C);
  // One task per row (b, y): it owns that row of both feature gradients, so the sums over d are
  // gathers with no races.
  torch::stable::parallel_for(0, s.B * H, detail::grain_rows(2 * W * D * C), [&](int64_t begin, int64_t end) {
    std::vector<acc_t> unit_left(C * W), unit_right(C * W), norm_left(W), norm_right(W);
    std::vector<acc_t> g_unit_left(C * W), g_unit_right(C * W), g_cost(W), projection(W);
    for (int64_t row = begin; row < end; ++row) {
      const int64_t b = row / H, y = row % H;
      // projection is free until unit_backward_row, so it is the norms' scratch.
      normalise_row(feat_left_ptr, left_strides, b, y, C, W, unit_left.data(), norm_left.data(), projection.data());
      normalise_row(feat_right_ptr, right_strides, b, y, C, W, unit_right.data(), norm_right.data(), projection.data());
      std::fill(g_unit_left.begin(), g_unit_left.end(), acc_t(0));
      std::fill(g_unit_right.begin(), g_unit_right.end(), acc_t(0));
      for (int64_t d = 0; d < D; ++d) {
        const scalar_t* gl = gl_ptr + ((b * D + d) * H + y) * W;
        const scalar_t* gr = gr_ptr + ((b * D + d) * H + y) * W;
        // Gradient on c(d, x), x >= d, from both volumes (corr_right holds it at column x - d).
        acc_t* __restrict__ g = g_cost.data();
        for (int64_t x = d; x < W; ++x) {
          g[x] = (static_cast<acc_t>(gl[x]) + static_cast<acc_t>(gr[x - d])) * inv_channels;
        }
        for (int64_t c = 0; c < C; ++c) {
          const acc_t* __restrict__ ul = unit_left.data() + c * W;
          const acc_t* __restrict__ ur = unit_right.data() + c * W;
          acc_t* __restrict__ gul = g_unit_left.data() + c * W;
          acc_t* __restrict__ gur = g_unit_right.data() + c * W;
          for (int64_t x = d; x < W; ++x) {
            gul[x] += g[x] * ur[x - d];
            gur[x - d] += g[x] * ul[x];
          }
        }
      }
      const int64_t row_start = b * C * H * W + y * W;
      unit_backward_row(unit_left.data(), norm_left.data(), g_unit_left.data(), C, W, H * W, projection.data(),
                        out_left_ptr + row_start);
      unit_backward_row(unit_right.data(), norm_right.data(), g_unit_right.data(), C, W, H * W, projection.data(),
                        out_right_ptr + row_start);
    }
  });
}

}  // namespace

std::tuple<Tensor, Tensor> correlation_volumes(const Tensor& feat_left, const Tensor& feat_right, int64_t max_disp) {
  check_arguments(feat_left, feat_right, max_disp);
  const Sizes s = sizes_of(feat_left, max_disp);
  // new_empty: feat_left's dtype and device, contiguous.
  auto corr_left = torch::stable::new_empty(feat_left, {s.B, 1, s.D, s.H, s.W});
  auto corr_right = torch::stable::new_empty(feat_left, {s.B, 1, s.D, s.H, s.W});
  if (corr_left.numel() == 0) return {corr_left, corr_right};
  LTNET_DISPATCH_FLOATING(feat_left.scalar_type(), kOp, [&] {
    correlation_volumes_impl<scalar_t>(feat_left, feat_right, s, corr_left.mutable_data_ptr<scalar_t>(),
                                       corr_right.mutable_data_ptr<scalar_t>());
  });
  return {corr_left, corr_right};
}

std::tuple<Tensor, Tensor> correlation_volumes_backward(const Tensor& grad_left_in, const Tensor& grad_right_in,
                                                        const Tensor& feat_left, const Tensor& feat_right,
                                                        int64_t max_disp) {
  check_arguments(feat_left, feat_right, max_disp);
  const Sizes s = sizes_of(feat_left, max_disp);
  const std::array<int64_t, 5> volume_shape{s.B, 1, s.D, s.H, s.W};
  const torch::headeronly::IntHeaderOnlyArrayRef volume(volume_shape.data(), volume_shape.size());
  LTNET_CHECK_VALUE(grad_left_in.sizes() == volume && grad_right_in.sizes() == volume, kBackwardOp,
                    ": grad_left and grad_right must be (", s.B, ", 1, ", s.D, ", ", s.H, ", ", s.W, "), got ",
                    detail::shape_string(grad_left_in), " and ", detail::shape_string(grad_right_in));
  auto grad_feat_left = torch::stable::new_empty(feat_left, {s.B, s.C, s.H, s.W});
  auto grad_feat_right = torch::stable::new_empty(feat_left, {s.B, s.C, s.H, s.W});
  if (grad_feat_left.numel() == 0) return {grad_feat_left, grad_feat_right};
  const auto grad_left = torch::stable::contiguous(torch::stable::to(grad_left_in, feat_left.scalar_type()));
  const auto grad_right = torch::stable::contiguous(torch::stable::to(grad_right_in, feat_left.scalar_type()));
  LTNET_DISPATCH_FLOATING(feat_left.scalar_type(), kOp, [&] {
    correlation_volumes_backward_impl<scalar_t>(
        feat_left, feat_right, grad_left.const_data_ptr<scalar_t>(), grad_right.const_data_ptr<scalar_t>(), s,
        grad_feat_left.mutable_data_ptr<scalar_t>(), grad_feat_right.mutable_data_ptr<scalar_t>());
  });
  return {grad_feat_left, grad_feat_right};
}

}  // namespace ltnet
