// Native CPU backend of crowdrl.sim.scenario / crowdrl.sim.rng: counter-based draws and the
// rejection-sampling placement of humans and robot, one env at a time, parallel over envs.
//
// A port of the torch code, not a new algorithm: the same RNG elements, the same rounds and
// CANDIDATES proposals per pending human, the same first-valid choice, the same same-round clash
// rejection against lower-indexed humans, the same MAX_ROUNDS fallback. Every floating-point
// expression is evaluated in the same order and precision as the torch code (Python scalars are
// rounded to the tensor dtype first, as torch does for a tensor-scalar op), so with
// -ffp-contract=off and no -ffast-math the only differences come from sin / cos: torch's CPU
// kernels use SLEEF's vectorised sin / cos (within 1 ulp), this file std::sin / std::cos. The
// draws themselves (mix32, uniform_at) are bitwise equal to rng.py.
//
// Ops (namespace crowdrl_scenario; all tensors contiguous CPU unless said otherwise):
//   uniform_at(key [E] i64, counter [E] i64, idx [R] i64, elem [R,K] i64 (any strides),
//              slot, double) -> [R,K] float32/float64
//   uniform_rows(key, counter, idx [R] or None, n, slot, double) -> [R,n] (BatchRNG.uniform)
//   sample_attributes(key, counter, idx [R], n, slot, r0, r1, v0, v1, double)
//              -> (radius [R,n], v_pref [R,n])
//   sample_robot(key, counter, idx [R], unicycle, arena, min_dist, slot, candidates, max_rounds,
//              double) -> (pos [R,2], goal [R,2], theta [R])
//   place_humans(key, counter, idx [b], todo [b,N] bool, pos [b,N,2], goal [b,N,2],
//              radius [b,N], v_pref [b,N], robot_pos [b,2], robot_goal [b,2], slot, circle,
//              goal_mode, centered, unicycle, circle_radius, square_width, robot_radius,
//              spawn_clearance, candidates, max_rounds) -> (pos, goal)
//   resample_humans(...): scenario.resample_humans in place on the whole batch
//   derive_key(parts [...] i64, one shape) -> [...] i64

#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>
#include <torch/library.h>

#include "../../csrc/tensor_checks.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <tuple>
#include <vector>

namespace {

constexpr double kPi = 3.14159265358979323846;  // math.pi

// ---- rng.py ----

inline uint32_t mix32(uint32_t x) {
  x ^= x >> 16;
  x *= 0x7FEB352Du;
  x ^= x >> 15;
  x *= 0x846CA68Bu;
  x ^= x >> 16;
  return x;
}

// rng.py's `base` of one env for one slot (int64 arithmetic there, masked to 32 bits inside mix32:
// the low 32 bits of int64 products and sums are those of uint32 ones).
inline uint32_t streamBase(int64_t key, int64_t counter, int64_t slot) {
  const uint32_t c = static_cast<uint32_t>(counter) * 0x632BE5ABu +
                     static_cast<uint32_t>(slot) * 0x85EBCA6Bu + 0x27D4EB2Fu;
  return mix32(static_cast<uint32_t>(key) ^ mix32(c));
}

template <typename T>
inline T uniformOf(uint32_t base, int64_t elem) {
  const uint32_t h = mix32(base ^ mix32(static_cast<uint32_t>(elem) * 0x9E3779B9u + 0x7F4A7C15u));
  // (h >> 8) < 2^24 converts exactly; the product by 2^-24 is exact
  return static_cast<T>(h >> 8) * static_cast<T>(1.0 / 16777216.0);
}

// One env's stream, by env row (key / counter gathered through idx).
struct Streams {
  const int64_t* key;
  const int64_t* counter;
  const int64_t* idx;
  int64_t envs;
  uint32_t base(int64_t row, int64_t slot) const {
    if (idx == nullptr) return streamBase(key[row], counter[row], slot);
    int64_t e = idx[row];
    if (e < 0) e += envs;  // negative indices count from the end, as in torch indexing
    return streamBase(key[e], counter[e], slot);
  }
};

Streams makeStreams(const at::Tensor& key, const at::Tensor& counter, const at::Tensor& idx) {
  TORCH_CHECK(key.device().is_cpu() && key.is_contiguous() && key.dim() == 1 &&
                  key.scalar_type() == at::kLong,
              "key must be a contiguous CPU int64 vector");
  TORCH_CHECK(counter.device().is_cpu() && counter.is_contiguous() &&
                  counter.sizes() == key.sizes() && counter.scalar_type() == at::kLong,
              "counter must be a contiguous CPU int64 vector like key");
  TORCH_CHECK(idx.device().is_cpu() && idx.is_contiguous() && idx.dim() == 1 &&
                  idx.scalar_type() == at::kLong,
              "idx must be a contiguous CPU int64 vector");
  const int64_t* ip = idx.const_data_ptr<int64_t>();
  const int64_t e = key.size(0);
  for (int64_t r = 0; r < idx.size(0); ++r) {
    TORCH_CHECK(ip[r] >= -e && ip[r] < e, "env index ", ip[r], " out of range for ", e, " envs");
  }
  return {key.const_data_ptr<int64_t>(), counter.const_data_ptr<int64_t>(), ip, e};
}

at::ScalarType floatType(bool dbl) { return dbl ? at::kDouble : at::kFloat; }

// Rows are handed out in chunks from a shared counter (threads that start late on shared cores
// take fewer); below `parallelRows` rows one thread runs (a fork/join on busy cores can cost more
// than the work).
template <typename F>
void forRows(int64_t rows, int64_t chunk, int64_t parallelRows, const F& body) {
  chunk = std::max<int64_t>(chunk, 1);
  const int64_t chunks = (rows + chunk - 1) / chunk;
  if (rows < parallelRows || chunks < 2 || at::get_num_threads() < 2) {
    body(0, rows);
    return;
  }
  std::atomic<int64_t> next{0};
  at::parallel_for(0, chunks, 1, [&](int64_t, int64_t) {
    for (int64_t c = next++; c < chunks; c = next++) {
      body(c * chunk, std::min(rows, (c + 1) * chunk));
    }
  });
}

template <typename T>
void uniformKernel(const Streams& s, const at::Tensor& elem, int64_t slot, at::Tensor& out) {
  const int64_t rows = elem.size(0), k = elem.size(1);
  const int64_t s0 = elem.stride(0), s1 = elem.stride(1);
  const int64_t* ep = elem.const_data_ptr<int64_t>();
  T* op = out.mutable_data_ptr<T>();
  const int64_t per = std::max<int64_t>(k, 1);
  forRows(rows, std::max<int64_t>(1, 8192 / per), std::max<int64_t>(1, 65536 / per),
          [&](int64_t r0, int64_t r1) {
            for (int64_t r = r0; r < r1; ++r) {
              const uint32_t b = s.base(r, slot);
              const int64_t* er = ep + r * s0;
              T* o = op + r * k;
              for (int64_t j = 0; j < k; ++j) o[j] = uniformOf<T>(b, er[j * s1]);
            }
          });
}

at::Tensor uniformAt(const at::Tensor& key, const at::Tensor& counter, const at::Tensor& idx,
                     const at::Tensor& elem, int64_t slot, bool dbl) {
  const Streams s = makeStreams(key, counter, idx);
  TORCH_CHECK(elem.device().is_cpu() && elem.dim() == 2 && elem.scalar_type() == at::kLong &&
                  elem.size(0) == idx.size(0),
              "elem must be a CPU int64 [R, K] tensor (R = len(idx))");
  at::Tensor out = at::empty({elem.size(0), elem.size(1)}, key.options().dtype(floatType(dbl)));
  if (dbl) {
    uniformKernel<double>(s, elem, slot, out);
  } else {
    uniformKernel<float>(s, elem, slot, out);
  }
  return out;
}

// BatchRNG.uniform: elements 0..n-1 of the streams of envs idx (None = all), [R, n].
at::Tensor uniformRows(const at::Tensor& key, const at::Tensor& counter,
                       const c10::optional<at::Tensor>& idx, int64_t n, int64_t slot, bool dbl) {
  const at::Tensor none = at::empty({0}, key.options());
  Streams s = makeStreams(key, counter, idx.has_value() ? *idx : none);
  const int64_t rows = idx.has_value() ? idx->size(0) : key.size(0);
  if (!idx.has_value()) s.idx = nullptr;
  at::Tensor out = at::empty({rows, n}, key.options().dtype(floatType(dbl)));
  auto run = [&](auto zero) {
    using T = decltype(zero);
    T* op = out.mutable_data_ptr<T>();
    const int64_t per = std::max<int64_t>(n, 1);
    forRows(rows, std::max<int64_t>(1, 8192 / per), std::max<int64_t>(1, 65536 / per),
            [&](int64_t r0, int64_t r1) {
              for (int64_t r = r0; r < r1; ++r) {
                const uint32_t b = s.base(r, slot);
                for (int64_t j = 0; j < n; ++j) op[r * n + j] = uniformOf<T>(b, j);
              }
            });
  };
  if (dbl) {
    run(0.0);
  } else {
    run(0.0f);
  }
  return out;
}

// rng.py's derive_key over parts already broadcast to one shape: h = mix32(h ^ mix32(p + C)).
at::Tensor deriveKey(at::TensorList parts) {
  TORCH_CHECK(!parts.empty(), "derive_key needs at least one part");
  for (const auto& p : parts) {
    TORCH_CHECK(p.device().is_cpu() && p.is_contiguous() && p.scalar_type() == at::kLong &&
                    p.sizes() == parts[0].sizes(),
                "derive_key parts must be contiguous CPU int64 tensors of one shape");
  }
  at::Tensor out = at::empty(parts[0].sizes(), parts[0].options());
  int64_t* op = out.mutable_data_ptr<int64_t>();
  const int64_t numel = out.numel();
  for (int64_t k = 0; k < numel; ++k) {
    uint32_t h = 0;
    for (const auto& p : parts) {
      h = mix32(h ^ mix32(static_cast<uint32_t>(p.const_data_ptr<int64_t>()[k]) + 0x9E3779B9u));
    }
    op[k] = static_cast<int64_t>(h);
  }
  return out;
}

// ---- scenario.py: sample_attributes ----

std::tuple<at::Tensor, at::Tensor> sampleAttributes(const at::Tensor& key,
                                                    const at::Tensor& counter,
                                                    const at::Tensor& idx, int64_t n, int64_t slot,
                                                    double r0, double r1, double v0, double v1,
                                                    bool dbl) {
  const Streams s = makeStreams(key, counter, idx);
  const int64_t rows = idx.size(0);
  auto opts = key.options().dtype(floatType(dbl));
  at::Tensor radius = at::empty({rows, n}, opts), vpref = at::empty({rows, n}, opts);
  auto run = [&](auto zero) {
    using T = decltype(zero);
    // r0 + (r1 - r0) * u: the Python differences are rounded to T, then one mul and one add
    const T ra = static_cast<T>(r0), rd = static_cast<T>(r1 - r0);
    const T va = static_cast<T>(v0), vd = static_cast<T>(v1 - v0);
    T* rp = radius.mutable_data_ptr<T>();
    T* vp = vpref.mutable_data_ptr<T>();
    for (int64_t r = 0; r < rows; ++r) {
      const uint32_t b = s.base(r, slot);
      for (int64_t h = 0; h < n; ++h) {
        rp[r * n + h] = ra + rd * uniformOf<T>(b, 2 * h);
        vp[r * n + h] = va + vd * uniformOf<T>(b, 2 * h + 1);
      }
    }
  };
  if (dbl) {
    run(0.0);
  } else {
    run(0.0f);
  }
  return {radius, vpref};
}

// ---- scenario.py: sample_robot ----

std::tuple<at::Tensor, at::Tensor, at::Tensor> sampleRobot(
    const at::Tensor& key, const at::Tensor& counter, const at::Tensor& idx, bool unicycle,
    double arena, double min_dist, int64_t slot, int64_t candidates, int64_t max_rounds,
    bool dbl) {
  const Streams s = makeStreams(key, counter, idx);
  const int64_t rows = idx.size(0);
  auto opts = key.options().dtype(floatType(dbl));
  at::Tensor pos = at::empty({rows, 2}, opts), goal = at::empty({rows, 2}, opts);
  at::Tensor theta = at::empty({rows}, opts);
  auto run = [&](auto zero) {
    using T = decltype(zero);
    const T a = static_cast<T>(arena), md = static_cast<T>(min_dist);
    const T twoPi = static_cast<T>(kPi);  // u * 2 * math.pi: (u * 2) * pi
    const T halfPi = static_cast<T>(kPi / 2);
    T* pp = pos.mutable_data_ptr<T>();
    T* gp = goal.mutable_data_ptr<T>();
    T* tp = theta.mutable_data_ptr<T>();
    for (int64_t row = 0; row < rows; ++row) {
      T sx = 0, sy = 0, gx = 0, gy = 0;  // zeros if no round found one (as the torch code)
      bool done = false;
      for (int64_t r = 0; r < max_rounds && !done; ++r) {
        const uint32_t b = s.base(row, slot + r);
        for (int64_t c = 0; c < candidates; ++c) {
          const int64_t e = 4 * c;
          const T u0 = uniformOf<T>(b, e), u1 = uniformOf<T>(b, e + 1);
          const T u2 = uniformOf<T>(b, e + 2), u3 = uniformOf<T>(b, e + 3);
          T px, py;
          if (unicycle) {
            const T ang = (u0 * T(2)) * twoPi;
            px = a * std::cos(ang);
            py = a * std::sin(ang);
          } else {
            px = (u0 * T(2) - T(1)) * a;
            py = (u1 * T(2) - T(1)) * a;
          }
          const T qx = (u2 * T(2) - T(1)) * a, qy = (u3 * T(2) - T(1)) * a;
          const T dx = px - qx, dy = py - qy;
          if (std::sqrt(dx * dx + dy * dy) >= md) {
            sx = px, sy = py, gx = qx, gy = qy;
            done = true;
            break;
          }
        }
      }
      pp[2 * row] = sx, pp[2 * row + 1] = sy;
      gp[2 * row] = gx, gp[2 * row + 1] = gy;
      tp[row] = unicycle ? (uniformOf<T>(s.base(row, slot - 1), 0) * T(2)) * twoPi : halfPi;
    }
  };
  if (dbl) {
    run(0.0);
  } else {
    run(0.0f);
  }
  return {pos, goal, theta};
}

// ---- scenario.py: place_humans ----

struct PlaceParams {
  int64_t n, slot, candidates, maxRounds;
  bool circle, goalMode, centered, unicycle;
  double circleRadius, squareWidth, robotRadius, clearance;
};

template <typename T>
struct PlaceData {
  const Streams* s;
  const bool* todo;
  const T *radius, *vpref, *robotPos, *robotGoal;
  T *pos, *goal;  // outputs, holding copies of the inputs
};

// Per-thread scratch for one env.
template <typename T>
struct Scratch {
  std::vector<char> pending, ok;
  std::vector<int64_t> order;
  std::vector<T> pts, minHr2;
  explicit Scratch(int64_t n) : pending(n), ok(n), order(n), pts(4 * n), minHr2(n) {}
};

template <typename T>
void placeEnv(const PlaceParams& q, const PlaceData<T>& d, int64_t row, Scratch<T>& w) {
  const int64_t n = q.n;
  const bool* todo = d.todo + row * n;
  const T* rad = d.radius + row * n;
  const T* vpr = d.vpref + row * n;
  T* P = d.pos + row * n * 2;
  T* G = d.goal + row * n * 2;
  const T rpx = d.robotPos[2 * row], rpy = d.robotPos[2 * row + 1];
  const T rgx = d.robotGoal[2 * row], rgy = d.robotGoal[2 * row + 1];
  int64_t left = 0;
  for (int64_t i = 0; i < n; ++i) {
    w.pending[i] = todo[i];
    left += todo[i] ? 1 : 0;
  }
  if (left == 0) return;
  const T clr = static_cast<T>(q.clearance);
  const T rr = static_cast<T>(q.robotRadius);
  for (int64_t i = 0; i < n; ++i) {
    const T m = (rad[i] + rr) + clr;  // radius + robot_radius + spawn_clearance, then ** 2
    w.minHr2[i] = m * m;
  }
  auto minHh2 = [&](int64_t i, int64_t j) {
    const T m = (rad[i] + rad[j]) + clr;
    return m * m;
  };
  const T R = static_cast<T>(q.circleRadius), W = static_cast<T>(q.squareWidth);
  const T pi = static_cast<T>(kPi), half = T(0.5);
  const T farMin = static_cast<T>(q.circleRadius / 2);
  const bool uniSpawn = q.unicycle && !q.goalMode;
  // the pairs of _clearance_pairs: (which own point, which point of the others)
  int pairA[2], pairC[2], npairs;
  if (q.goalMode) {
    if (q.circle) {
      pairA[0] = 1, pairC[0] = 0, pairA[1] = 1, pairC[1] = 1, npairs = 2;
    } else {
      pairA[0] = 1, pairC[0] = 1, npairs = 1;
    }
  } else if (q.circle) {
    pairA[0] = 0, pairC[0] = 0, pairA[1] = 0, pairC[1] = 1, npairs = 2;
  } else {
    pairA[0] = 0, pairC[0] = 0, pairA[1] = 1, pairC[1] = 1, npairs = 2;
  }
  const int64_t perHuman = q.candidates * 4;
  for (int64_t r = 0; r < q.maxRounds && left > 0; ++r) {
    const uint32_t base = d.s->base(row, q.slot + r);
    const bool last = r == q.maxRounds - 1;
    int64_t np = 0;
    for (int64_t i = 0; i < n; ++i) {
      if (w.pending[i]) w.order[np++] = i;
    }
    for (int64_t t = 0; t < np; ++t) {
      const int64_t i = w.order[t];
      const T hx = P[2 * i], hy = P[2 * i + 1];
      const T vp = vpr[i];
      T sign = 1;  // square crossing, new goal: opposite side of the current position
      if (q.goalMode && !q.circle) sign = hx > T(0) ? T(-1) : T(1);  // -sign(x), 0 (and NaN) -> 1
      bool found = false;
      T c0x = 0, c0y = 0, c0gx = 0, c0gy = 0;
      for (int64_t c = 0; c < q.candidates && !found; ++c) {
        const int64_t e = i * perHuman + 4 * c;
        const T u0 = uniformOf<T>(base, e), u1 = uniformOf<T>(base, e + 1);
        const T u2 = uniformOf<T>(base, e + 2);
        T px, py, gx, gy;  // _propose
        if (q.circle) {
          const T ang = (u0 * T(2)) * pi;
          T nx, ny;
          if (q.centered) {
            nx = (u1 - half) * vp, ny = (u2 - half) * vp;
          } else {
            nx = u1 * T(2), ny = u2 * T(2);
          }
          px = R * std::cos(ang) + nx;
          py = R * std::sin(ang) + ny;
          gx = -px, gy = -py;
        } else {
          const T u3 = uniformOf<T>(base, e + 3);
          T sg = sign, ugy = u0;  // goal mode: u0 draws no side
          if (!q.goalMode) {  // the goal's y: a fifth draw, after the [N, C, 4] block
            sg = u0 > half ? T(1) : T(-1);
            ugy = uniformOf<T>(base, n * perHuman + i * q.candidates + c);
          }
          px = ((u1 * W) * half) * sg;
          py = (u2 - half) * W;
          gx = ((u3 * W) * half) * (-sg);
          gy = (ugy - half) * W;
        }
        if (q.goalMode) {  // the proposal is a new goal; the start stays
          gx = px, gy = py, px = hx, py = hy;
        }
        if (c == 0) c0x = px, c0y = py, c0gx = gx, c0gy = gy;
        bool bad = false;
        for (int k = 0; k < npairs && !bad; ++k) {
          const T mx = pairA[k] ? gx : px, my = pairA[k] ? gy : py;
          const T ox = pairC[k] ? rgx : rpx, oy = pairC[k] ? rgy : rpy;
          const T dx = mx - ox, dy = my - oy;
          if (dx * dx + dy * dy < w.minHr2[i]) {
            bad = true;
            break;
          }
          const T* other = pairC[k] ? G : P;
          const T mm = mx * mx + my * my;
          for (int64_t j = 0; j < n; ++j) {
            if (w.pending[j] || j == i) continue;
            const T bx = other[2 * j], by = other[2 * j + 1];
            // _sq_dist: |a|^2 + |b|^2 - 2 a.b
            const T sq = (mm + (bx * bx + by * by)) - T(2) * (mx * bx + my * by);
            if (sq < minHh2(i, j)) {
              bad = true;
              break;
            }
          }
        }
        bool valid = !bad;
        if (valid && uniSpawn) {
          const T dx = px - rpx, dy = py - rpy;
          valid = std::sqrt(dx * dx + dy * dy) >= farMin;
        }
        if (valid) {
          T* pt = &w.pts[4 * i];
          pt[0] = px, pt[1] = py, pt[2] = gx, pt[3] = gy;
          found = true;
        }
      }
      if (!found && last) {  // the reference would loop forever: take the first proposal
        T* pt = &w.pts[4 * i];
        pt[0] = c0x, pt[1] = c0y, pt[2] = c0gx, pt[3] = c0gy;
        found = true;
      }
      w.ok[i] = found;
    }
    // a human whose choice clashes with a lower-indexed human's choice of this round retries
    for (int64_t t = np - 1; t >= 0; --t) {  // backwards: accepting i changes no j < i's test
      const int64_t i = w.order[t];
      if (!w.ok[i]) continue;
      const T* pi_ = &w.pts[4 * i];
      bool rejected = false;
      for (int64_t u = 0; u < t && !rejected; ++u) {
        const int64_t j = w.order[u];
        if (!w.ok[j]) continue;
        const T* pj = &w.pts[4 * j];
        const T lim = minHh2(i, j);
        for (int k = 0; k < npairs; ++k) {
          const T dx = pi_[2 * pairA[k]] - pj[2 * pairC[k]];
          const T dy = pi_[2 * pairA[k] + 1] - pj[2 * pairC[k] + 1];
          if (dx * dx + dy * dy < lim) {
            rejected = true;
            break;
          }
        }
      }
      if (!rejected) {
        P[2 * i] = pi_[0], P[2 * i + 1] = pi_[1];
        G[2 * i] = pi_[2], G[2 * i + 1] = pi_[3];
        w.pending[i] = 0;
        --left;
      }
    }
  }
}

std::tuple<at::Tensor, at::Tensor> placeHumans(
    const at::Tensor& key, const at::Tensor& counter, const at::Tensor& idx,
    const at::Tensor& todo, const at::Tensor& pos, const at::Tensor& goal,
    const at::Tensor& radius, const at::Tensor& v_pref, const at::Tensor& robot_pos,
    const at::Tensor& robot_goal, int64_t slot, bool circle, bool goal_mode, bool centered,
    bool unicycle, double circle_radius, double square_width, double robot_radius,
    double spawn_clearance, int64_t candidates, int64_t max_rounds) {
  const Streams s = makeStreams(key, counter, idx);
  TORCH_CHECK(pos.dim() == 3 && pos.size(2) == 2, "pos must be [b, N, 2]");
  const int64_t b = pos.size(0), n = pos.size(1);
  TORCH_CHECK(idx.size(0) == b, "idx must have one env per row of pos");
  const auto dtype = pos.scalar_type();
  TORCH_CHECK(dtype == at::kFloat || dtype == at::kDouble, "float32 or float64 required");
  const auto check = &crowdrl::checkTensor;
  check(todo, "todo", {b, n}, at::kBool);
  check(pos, "pos", {b, n, 2}, dtype);
  check(goal, "goal", {b, n, 2}, dtype);
  check(radius, "radius", {b, n}, dtype);
  check(v_pref, "v_pref", {b, n}, dtype);
  check(robot_pos, "robot_pos", {b, 2}, dtype);
  check(robot_goal, "robot_goal", {b, 2}, dtype);
  at::Tensor out_pos = pos.clone(), out_goal = goal.clone();
  const PlaceParams q{n, slot, candidates, max_rounds, circle, goal_mode, centered, unicycle,
                      circle_radius, square_width, robot_radius, spawn_clearance};
  // work per env ~ pending humans x N; ~32k pair tests per chunk, one thread below ~4 chunks
  const bool* tp = todo.const_data_ptr<bool>();
  int64_t pendingTotal = 0;
  for (int64_t k = 0; k < b * n; ++k) pendingTotal += tp[k] ? 1 : 0;
  const int64_t perEnv = std::max<int64_t>(1, (pendingTotal * std::max<int64_t>(n, 1)) /
                                                  std::max<int64_t>(b, 1));
  const int64_t chunk = std::max<int64_t>(1, 32768 / perEnv);
  auto run = [&](auto zero) {
    using T = decltype(zero);
    const PlaceData<T> d{&s,
                         tp,
                         radius.const_data_ptr<T>(),
                         v_pref.const_data_ptr<T>(),
                         robot_pos.const_data_ptr<T>(),
                         robot_goal.const_data_ptr<T>(),
                         out_pos.mutable_data_ptr<T>(),
                         out_goal.mutable_data_ptr<T>()};
    forRows(b, chunk, 4 * chunk, [&](int64_t r0, int64_t r1) {
      Scratch<T> w(n);
      for (int64_t row = r0; row < r1; ++row) placeEnv<T>(q, d, row, w);
    });
  };
  if (dtype == at::kDouble) {
    run(0.0);
  } else {
    run(0.0f);
  }
  return {out_pos, out_goal};
}

// resample_humans, in place on the whole batch: envs without a selected human are skipped (the
// streams are per env, so this equals the torch code's gather / place / scatter). Respawn: fresh
// attributes of the selected humans (as sample_attributes at `attr_slot`), a spawn placement and
// velocity 0; otherwise a goal placement.
void resampleHumans(const at::Tensor& key, const at::Tensor& counter, const at::Tensor& which,
                    const at::Tensor& pos, const at::Tensor& goal, const at::Tensor& vel,
                    const at::Tensor& radius, const at::Tensor& v_pref,
                    const at::Tensor& robot_pos, const at::Tensor& robot_goal, bool respawn,
                    bool randomize, int64_t attr_slot, double r0, double r1, double v0,
                    double v1, int64_t slot, bool circle, bool centered, bool unicycle,
                    double circle_radius, double square_width, double robot_radius,
                    double spawn_clearance, int64_t candidates, int64_t max_rounds) {
  TORCH_CHECK(pos.dim() == 3 && pos.size(2) == 2, "human_pos must be [B, N, 2]");
  const int64_t b = pos.size(0), n = pos.size(1);
  const at::Tensor none = at::empty({0}, key.options());
  Streams s = makeStreams(key, counter, none);
  s.idx = nullptr;
  TORCH_CHECK(key.size(0) == b, "one stream per env required");
  const auto dtype = pos.scalar_type();
  TORCH_CHECK(dtype == at::kFloat || dtype == at::kDouble, "float32 or float64 required");
  const auto check = &crowdrl::checkTensor;
  check(which, "which", {b, n}, at::kBool);
  check(goal, "human_goal", {b, n, 2}, dtype);
  check(vel, "human_vel", {b, n, 2}, dtype);
  check(radius, "human_radius", {b, n}, dtype);
  check(v_pref, "human_v_pref", {b, n}, dtype);
  check(robot_pos, "robot_pos", {b, 2}, dtype);
  check(robot_goal, "robot_goal", {b, 2}, dtype);
  const PlaceParams q{n, slot, candidates, max_rounds, circle, !respawn, centered, unicycle,
                      circle_radius, square_width, robot_radius, spawn_clearance};
  const bool* wp = which.const_data_ptr<bool>();
  int64_t total = 0;
  for (int64_t k = 0; k < b * n; ++k) total += wp[k] ? 1 : 0;
  if (total == 0) return;
  const int64_t perEnv = std::max<int64_t>(1, (total * std::max<int64_t>(n, 1)) / b);
  const int64_t chunk = std::max<int64_t>(1, 32768 / perEnv);
  auto run = [&](auto zero) {
    using T = decltype(zero);
    T* rad = radius.mutable_data_ptr<T>();
    T* vpr = v_pref.mutable_data_ptr<T>();
    T* vl = vel.mutable_data_ptr<T>();
    const PlaceData<T> d{&s, wp, rad, vpr, robot_pos.const_data_ptr<T>(),
                         robot_goal.const_data_ptr<T>(), pos.mutable_data_ptr<T>(),
                         goal.mutable_data_ptr<T>()};
    // sample_attributes' expressions; constants when not randomised (ones * value)
    const T ra = static_cast<T>(r0), rd = static_cast<T>(r1 - r0);
    const T va = static_cast<T>(v0), vd = static_cast<T>(v1 - v0);
    forRows(b, chunk, 4 * chunk, [&](int64_t e0, int64_t e1) {
      Scratch<T> w(n);
      for (int64_t row = e0; row < e1; ++row) {
        const bool* wr = wp + row * n;
        bool any = false;
        for (int64_t i = 0; i < n && !any; ++i) any = wr[i];
        if (!any) continue;
        if (respawn) {
          const uint32_t base = randomize ? s.base(row, attr_slot) : 0u;
          for (int64_t i = 0; i < n; ++i) {
            if (!wr[i]) continue;
            if (randomize) {
              rad[row * n + i] = ra + rd * uniformOf<T>(base, 2 * i);
              vpr[row * n + i] = va + vd * uniformOf<T>(base, 2 * i + 1);
            } else {
              rad[row * n + i] = ra, vpr[row * n + i] = va;
            }
          }
        }
        placeEnv<T>(q, d, row, w);
        if (respawn) {
          for (int64_t i = 0; i < n; ++i) {
            if (wr[i]) vl[2 * (row * n + i)] = T(0), vl[2 * (row * n + i) + 1] = T(0);
          }
        }
      }
    });
  };
  if (dtype == at::kDouble) {
    run(0.0);
  } else {
    run(0.0f);
  }
}

}  // namespace

TORCH_LIBRARY(crowdrl_scenario, m) {
  m.def("derive_key(Tensor[] parts) -> Tensor");
  m.def("uniform_rows(Tensor key, Tensor counter, Tensor? idx, int n, int slot, bool dbl) "
        "-> Tensor");
  m.def("resample_humans(Tensor key, Tensor counter, Tensor which, Tensor(a!) pos, "
        "Tensor(b!) goal, Tensor(c!) vel, Tensor(d!) radius, Tensor(e!) v_pref, "
        "Tensor robot_pos, Tensor robot_goal, bool respawn, bool randomize, int attr_slot, "
        "float r0, float r1, float v0, float v1, int slot, bool circle, bool centered, "
        "bool unicycle, float circle_radius, float square_width, float robot_radius, "
        "float spawn_clearance, int candidates, int max_rounds) -> ()");
  m.def("uniform_at(Tensor key, Tensor counter, Tensor idx, Tensor elem, int slot, bool dbl) "
        "-> Tensor");
  m.def("sample_attributes(Tensor key, Tensor counter, Tensor idx, int n, int slot, float r0, "
        "float r1, float v0, float v1, bool dbl) -> (Tensor, Tensor)");
  m.def("sample_robot(Tensor key, Tensor counter, Tensor idx, bool unicycle, float arena, "
        "float min_dist, int slot, int candidates, int max_rounds, bool dbl) "
        "-> (Tensor, Tensor, Tensor)");
  m.def("place_humans(Tensor key, Tensor counter, Tensor idx, Tensor todo, Tensor pos, "
        "Tensor goal, Tensor radius, Tensor v_pref, Tensor robot_pos, Tensor robot_goal, "
        "int slot, bool circle, bool goal_mode, bool centered, bool unicycle, "
        "float circle_radius, float square_width, float robot_radius, float spawn_clearance, "
        "int candidates, int max_rounds) -> (Tensor, Tensor)");
}

TORCH_LIBRARY_IMPL(crowdrl_scenario, CPU, m) {
  m.impl("uniform_at", &uniformAt);
  m.impl("sample_attributes", &sampleAttributes);
  m.impl("sample_robot", &sampleRobot);
  m.impl("place_humans", &placeHumans);
  m.impl("derive_key", &deriveKey);
  m.impl("uniform_rows", &uniformRows);
  m.impl("resample_humans", &resampleHumans);
}
