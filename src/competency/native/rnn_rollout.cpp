// The planner's inner loop in one pass per step: a deterministic RNN (a GRU cell and a
// one-hidden-layer SiLU head, competency.models.rnn) rolled through a chunk of candidate
// action sequences. The two larger matmuls per step (the GRU's hidden-to-hidden and the
// head's hidden layer) go to ATen; everything else of a row (the GRU's input gates from a
// state of a few dims and the action, its gate arithmetic, the head's SiLU and output
// layer, the next state) is one loop over the row while it sits in cache. Eager torch runs
// that as a dozen elementwise passes over the whole chunk, which cost this CPU twice the
// matmuls (docs/results/speed.md). competency/native/__init__.py compiles it on first use.
//
// The weights arrive folded by the caller: the input normalisation into the input-gate
// weights and bias (with the hidden biases of the reset and update gates), the change's
// de-normalisation into the output layer, so that s_next = s + W2 silu(W1 h + b1) + b2.

#include <torch/extension.h>

#include <cstdint>
#include <cstring>
#include <vector>

namespace {

// exp(x) in float: 2^n p(r), r = x - n ln 2 in [-ln 2 / 2, ln 2 / 2], with Cephes' expf
// polynomial. Straight-line arithmetic, so a loop of it vectorises with no vector math
// library; NaN passes through (comparisons with NaN are false) and |x| past 88 saturates.
inline float exp_f(float x) {
  x = x > 88.3762626647949f ? 88.3762626647949f : x;
  x = x < -87.3365478515625f ? -87.3365478515625f : x;
  const float n = (x * 1.44269504088896341f + 12582912.f) - 12582912.f;  // round to nearest
  float r = x - n * 0.693359375f;
  r = r + n * 2.12194440e-4f;
  float p = 1.9875691500e-4f;
  p = p * r + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  p = p * r * r + r + 1.0f;
  const int32_t bits = (static_cast<int32_t>(n) + 127) << 23;
  float scale;
  std::memcpy(&scale, &bits, sizeof scale);
  return p * scale;
}

inline float sigmoid_f(float x) { return 1.f / (1.f + exp_f(-x)); }

void check(const torch::Tensor& t, int64_t dim, const char* name) {
  TORCH_CHECK(t.dim() == dim, "rnn_rollout: ", name, " must have ", dim, " dims");
  TORCH_CHECK(t.scalar_type() == torch::kFloat32, "rnn_rollout: ", name, " must be float32");
  TORCH_CHECK(t.is_contiguous() && t.device().is_cpu(), "rnn_rollout: ", name,
              " must be a contiguous CPU tensor");
}

}  // namespace

// s0 [R, S], h0 [R, H], actions [R, T, A]; Ws [S, 3H], Wa [A, 3H], bx [3H] (the folded input
// gates: gi = bx + s Ws + a Wa, with the reset and update gates' hidden biases in bx); Whh
// [3H, H] and bhn [H] (the new gate's hidden bias, which the reset gate scales); W1 [D, H],
// b1 [D]; W2 [S, D], b2 [S]. Returns the states after each step, [R, T, S].
torch::Tensor rnn_rollout(torch::Tensor s0, torch::Tensor h0, torch::Tensor actions,
                          torch::Tensor Ws, torch::Tensor Wa, torch::Tensor bx,
                          torch::Tensor Whh, torch::Tensor bhn, torch::Tensor W1,
                          torch::Tensor b1, torch::Tensor W2, torch::Tensor b2) {
  check(s0, 2, "s0"); check(h0, 2, "h0"); check(actions, 3, "actions");
  check(Ws, 2, "Ws"); check(Wa, 2, "Wa"); check(bx, 1, "bx"); check(Whh, 2, "Whh");
  check(bhn, 1, "bhn"); check(W1, 2, "W1"); check(b1, 1, "b1"); check(W2, 2, "W2");
  check(b2, 1, "b2");
  const int64_t R = s0.size(0), S = s0.size(1), H = h0.size(1);
  const int64_t T = actions.size(1), A = actions.size(2), D = W1.size(0), G = 3 * H;
  TORCH_CHECK(h0.size(0) == R && actions.size(0) == R, "rnn_rollout: rows differ");
  TORCH_CHECK(Ws.size(0) == S && Ws.size(1) == G && Wa.size(0) == A && Wa.size(1) == G &&
                  bx.size(0) == G && Whh.size(0) == G && Whh.size(1) == H &&
                  bhn.size(0) == H && W1.size(1) == H && b1.size(0) == D &&
                  W2.size(0) == S && W2.size(1) == D && b2.size(0) == S,
              "rnn_rollout: weight shapes do not fit");
  auto out = torch::empty({R, T, S}, s0.options());
  auto s = s0.clone();
  auto h = h0.clone();
  auto gh = torch::empty({R, G}, s0.options());
  auto z = torch::empty({R, D}, s0.options());
  const auto WhhT = Whh.t(), W1T = W1.t();
  const float* __restrict__ ws = Ws.data_ptr<float>();
  const float* __restrict__ wa = Wa.data_ptr<float>();
  const float* __restrict__ pbx = bx.data_ptr<float>();
  const float* __restrict__ pbhn = bhn.data_ptr<float>();
  const float* __restrict__ pb1 = b1.data_ptr<float>();
  const float* __restrict__ pw2 = W2.data_ptr<float>();
  const float* __restrict__ pb2 = b2.data_ptr<float>();
  const float* __restrict__ pa = actions.data_ptr<float>();
  float* __restrict__ ps = s.data_ptr<float>();
  float* __restrict__ ph = h.data_ptr<float>();
  float* __restrict__ pgh = gh.data_ptr<float>();
  float* __restrict__ pz = z.data_ptr<float>();
  float* __restrict__ po = out.data_ptr<float>();
  std::vector<float> buffer(G);
  float* __restrict__ g = buffer.data();
  for (int64_t t = 0; t < T; ++t) {
    at::mm_out(gh, h, WhhT);
    for (int64_t r = 0; r < R; ++r) {  // the GRU cell, row by row
      const float* ar = pa + (r * T + t) * A;
      const float* sr = ps + r * S;
      const float* hg = pgh + r * G;
      float* hr = ph + r * H;
#pragma omp simd
      for (int64_t j = 0; j < G; ++j) g[j] = pbx[j];
      for (int64_t k = 0; k < S; ++k) {
        const float v = sr[k];
        const float* w = ws + k * G;
#pragma omp simd
        for (int64_t j = 0; j < G; ++j) g[j] += v * w[j];
      }
      for (int64_t k = 0; k < A; ++k) {
        const float v = ar[k];
        const float* w = wa + k * G;
#pragma omp simd
        for (int64_t j = 0; j < G; ++j) g[j] += v * w[j];
      }
#pragma omp simd
      for (int64_t j = 0; j < H; ++j) {
        const float reset = sigmoid_f(g[j] + hg[j]);
        const float update = sigmoid_f(g[H + j] + hg[H + j]);
        const float x = g[2 * H + j] + reset * (hg[2 * H + j] + pbhn[j]);
        const float n = 2.f * sigmoid_f(2.f * x) - 1.f;  // tanh
        hr[j] = n + update * (hr[j] - n);
      }
    }
    at::mm_out(z, h, W1T);
    for (int64_t r = 0; r < R; ++r) {  // the head and the next state, row by row
      float* zr = pz + r * D;
      float* sr = ps + r * S;
#pragma omp simd
      for (int64_t j = 0; j < D; ++j) {
        const float v = zr[j] + pb1[j];
        zr[j] = v * sigmoid_f(v);
      }
      for (int64_t m = 0; m < S; ++m) {
        const float* w = pw2 + m * D;
        float acc = 0.f;
#pragma omp simd reduction(+ : acc)
        for (int64_t j = 0; j < D; ++j) acc += w[j] * zr[j];
        sr[m] += acc + pb2[m];
        po[(r * T + t) * S + m] = sr[m];
      }
    }
  }
  return out;
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("rnn_rollout", &rnn_rollout, "the planner's RNN rollout (see the source's header)",
        pybind11::call_guard<pybind11::gil_scoped_release>());
}
