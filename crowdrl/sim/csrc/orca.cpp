// Native CPU backend of crowdrl.sim.orca: RVO2 2.0's ORCA (agents only, no obstacles).
//
// A line-by-line port of RVO2's Agent::computeNeighbors (brute force over the agents of the same
// batch element instead of the kd-tree; the kept set is the same), Agent::computeNewVelocity and
// linearProgram1/2/3 (numObstLines = 0). Every expression is evaluated in the same order and in
// the same precision as RVO2: float inputs compute in float like RVO2's Vector2 (so the results
// can be bit-identical to RVO2's), double inputs in double. Build without -ffast-math and with
// -ffp-contract=off: reassociation or fused multiply-adds would change the rounding.
//
// op crowdrl::orca_velocities(pos [S,N,2], vel [S,N,2], pref_vel [S,N,2], radius [S,N],
//     max_speed [S,N], neighbor_dist [S], max_neighbors [S] int64, time_horizon [S], dt [S],
//     mask [S,N] bool) -> new_vel [S,N,2]; all contiguous CPU tensors of one float dtype (except
//     max_neighbors and mask). Masked agents are no one's neighbour and get zero velocity.

#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/empty_like.h>
#include <torch/library.h>

#include "../../csrc/tensor_checks.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

namespace {

// RVO2's Vector2 operations, with its exact expressions (a / s multiplies by 1 / s).
template <typename T>
struct Vec {
  T x, y;
};

template <typename T>
inline Vec<T> operator+(Vec<T> a, Vec<T> b) { return {a.x + b.x, a.y + b.y}; }
template <typename T>
inline Vec<T> operator-(Vec<T> a, Vec<T> b) { return {a.x - b.x, a.y - b.y}; }
template <typename T>
inline Vec<T> operator-(Vec<T> a) { return {-a.x, -a.y}; }
template <typename T>
inline Vec<T> operator*(T s, Vec<T> a) { return {s * a.x, s * a.y}; }
template <typename T>
inline Vec<T> operator*(Vec<T> a, T s) { return {a.x * s, a.y * s}; }
template <typename T>
inline Vec<T> operator/(Vec<T> a, T s) {
  const T inv = T(1) / s;
  return {a.x * inv, a.y * inv};
}
template <typename T>
inline T dot(Vec<T> a, Vec<T> b) { return a.x * b.x + a.y * b.y; }
template <typename T>
inline T det(Vec<T> a, Vec<T> b) { return a.x * b.y - a.y * b.x; }
template <typename T>
inline T absSq(Vec<T> a) { return dot(a, a); }
template <typename T>
inline T sqr(T s) { return s * s; }
template <typename T>
inline Vec<T> normalize(Vec<T> a) { return a / std::sqrt(absSq(a)); }

// RVO2's RVO_EPSILON (a float constant there; the double build uses the double nearest 1e-5).
template <typename T>
constexpr T kEpsilon = T(1e-5);
template <>
constexpr float kEpsilon<float> = 0.00001f;

// An [N, 2] array read as Vec (no type punning).
template <typename T>
struct Vec2Array {
  const T* data;
  Vec<T> operator[](int64_t i) const { return {data[2 * i], data[2 * i + 1]}; }
};

template <typename T>
struct Line {
  Vec<T> point, direction;
};

template <typename T>
struct Neighbor {
  T dist_sq;
  int64_t index;
};

// Candidate lists up to this long are ranked in a stack array (longer ones, RVO2's insertion);
// the other scratch is sized for at least this many neighbours.
constexpr int64_t kStackLines = 64;

template <typename T>
bool linearProgram1(const Line<T>* lines, int64_t lineNo, T radius, Vec<T> optVelocity,
                    bool directionOpt, Vec<T>& result) {
  const Line<T>& line = lines[lineNo];
  const T dotProduct = dot(line.point, line.direction);
  const T discriminant = sqr(dotProduct) + sqr(radius) - absSq(line.point);
  if (discriminant < T(0)) {
    return false;  // the max-speed circle fully invalidates line lineNo
  }
  const T sqrtDiscriminant = std::sqrt(discriminant);
  T tLeft = -dotProduct - sqrtDiscriminant;
  T tRight = -dotProduct + sqrtDiscriminant;
  for (int64_t i = 0; i < lineNo; ++i) {
    const T denominator = det(line.direction, lines[i].direction);
    const T numerator = det(lines[i].direction, line.point - lines[i].point);
    if (std::fabs(denominator) <= kEpsilon<T>) {  // (almost) parallel
      if (numerator < T(0)) {
        return false;
      }
      continue;
    }
    const T t = numerator / denominator;
    if (denominator >= T(0)) {
      tRight = std::min(tRight, t);  // line i bounds line lineNo on the right
    } else {
      tLeft = std::max(tLeft, t);  // ... on the left
    }
    if (tLeft > tRight) {
      return false;
    }
  }
  if (directionOpt) {
    result = line.point + (dot(optVelocity, line.direction) > T(0) ? tRight : tLeft) *
                              line.direction;
  } else {
    const T t = dot(line.direction, optVelocity - line.point);
    if (t < tLeft) {
      result = line.point + tLeft * line.direction;
    } else if (t > tRight) {
      result = line.point + tRight * line.direction;
    } else {
      result = line.point + t * line.direction;
    }
  }
  return true;
}

// Returns the index of the line whose linearProgram1 failed (result is then the one from before
// that line: linearProgram1 leaves it untouched on failure), or numLines on success.
template <typename T>
int64_t linearProgram2(const Line<T>* lines, int64_t numLines, T radius, Vec<T> optVelocity,
                       bool directionOpt, Vec<T>& result) {
  if (directionOpt) {
    result = optVelocity * radius;
  } else if (absSq(optVelocity) > sqr(radius)) {
    result = normalize(optVelocity) * radius;
  } else {
    result = optVelocity;
  }
  for (int64_t i = 0; i < numLines; ++i) {
    if (det(lines[i].direction, lines[i].point - result) > T(0) &&
        !linearProgram1(lines, i, radius, optVelocity, directionOpt, result)) {
      return i;
    }
  }
  return numLines;
}

// numObstLines = 0; projLines is scratch for up to numLines lines.
template <typename T>
void linearProgram3(const Line<T>* lines, int64_t numLines, int64_t beginLine, T radius,
                    Vec<T>& result, Line<T>* projLines) {
  T distance = T(0);
  for (int64_t i = beginLine; i < numLines; ++i) {
    const Line<T>& li = lines[i];
    if (det(li.direction, li.point - result) <= distance) {
      continue;  // result satisfies constraint i (within the current distance)
    }
    int64_t numProj = 0;
    for (int64_t j = 0; j < i; ++j) {
      const Line<T>& lj = lines[j];
      Line<T> line;
      const T determinant = det(li.direction, lj.direction);
      if (std::fabs(determinant) <= kEpsilon<T>) {  // lines i and j are parallel
        if (dot(li.direction, lj.direction) > T(0)) {
          continue;  // same direction
        }
        line.point = T(0.5) * (li.point + lj.point);
      } else {
        line.point = li.point + (det(lj.direction, li.point - lj.point) / determinant) *
                                    li.direction;
      }
      line.direction = normalize(lj.direction - li.direction);
      projLines[numProj++] = line;
    }
    const Vec<T> tempResult = result;
    if (linearProgram2(projLines, numProj, radius, Vec<T>{-li.direction.y, li.direction.x},
                       true, result) < numProj) {
      result = tempResult;  // only possible through floating-point error: keep the result
    }
    distance = det(li.direction, li.point - result);
  }
}

// RVO2's computeNeighbors for agent `self` of a batch element (brute force over its agents).
// RVO2's insertion-sorted list keeps a candidate only if strictly closer than the range, which
// shrinks to the farthest kept one once the list is full. With the candidates in index order (as
// the torch port's stable sort) that is: the first maxNeighbors candidates in (distSq, index)
// order, sorted so. Up to kStackLines candidates (the usual case) are placed by rank, which is
// branch-free and vectorises; more go through RVO2's insertion. `scratch` holds kStackLines
// candidates.
template <typename T>
int64_t computeNeighbors(Vec2Array<T> pos, const bool* mask, int64_t n, int64_t self,
                         int64_t maxNeighbors, T neighborDist, Neighbor<T>* out,
                         Neighbor<T>* scratch) {
  if (maxNeighbors <= 0) {
    return 0;
  }
  const T rangeSq0 = sqr(neighborDist);
  const Vec<T> position = pos[self];
  int64_t c = 0;  // candidates within range, in index order
  bool many = false;
  for (int64_t j = 0; j < n; ++j) {
    const T distSq = absSq(position - pos[j]);  // absSq(position_ - other->position_)
    if (j != self && mask[j] && distSq < rangeSq0) {
      if (c == kStackLines) {
        many = true;
        break;
      }
      scratch[c++] = Neighbor<T>{distSq, j};
    }
  }
  if (!many) {
    // rank(a) = #{b: d[b] < d[a]} (a vectorised count over +inf padding), then tied candidates
    // take the next free slots in index order.
    T d[kStackLines + 4];
    const int64_t padded = (c + 3) & ~int64_t(3);
    for (int64_t a = 0; a < padded; ++a) {
      d[a] = a < c ? scratch[a].dist_sq : std::numeric_limits<T>::infinity();
    }
    const int64_t count = std::min(c, maxNeighbors);
    uint64_t used = 0;  // slots taken (c <= 64)
    for (int64_t a = 0; a < c; ++a) {
      const T da = d[a];
      int32_t rank = 0;
      for (int64_t b = 0; b < padded; ++b) {
        rank += d[b] < da;
      }
      while ((used >> rank) & 1u) {
        ++rank;
      }
      used |= uint64_t(1) << rank;
      if (rank < count) {
        out[rank] = scratch[a];
      }
    }
    return count;
  }
  // RVO2's insertAgentNeighbor over all agents.
  T rangeSq = rangeSq0;
  int64_t count = 0;
  for (int64_t j = 0; j < n; ++j) {
    const T distSq = absSq(position - pos[j]);
    if (j == self || !mask[j] || !(distSq < rangeSq)) {
      continue;
    }
    if (count < maxNeighbors) {
      ++count;
    }
    int64_t i = count - 1;
    while (i != 0 && distSq < out[i - 1].dist_sq) {
      out[i] = out[i - 1];
      --i;
    }
    out[i] = Neighbor<T>{distSq, j};
    if (count == maxNeighbors) {
      rangeSq = out[count - 1].dist_sq;
    }
  }
  return count;
}

// The ORCA line of an agent for one neighbour, before `line.point = velocity_ + 0.5f * u`.
template <typename T>
struct OrcaLine {
  Vec<T> direction, u;
};

// computeNewVelocity's loop body for the agent at (position, velocity, radius) and `other`.
template <typename T>
OrcaLine<T> computeOrcaLine(Vec<T> position, Vec<T> velocity, T radius, Vec<T> otherPosition,
                            Vec<T> otherVelocity, T otherRadius, T invTimeHorizon,
                            T invTimeStep) {
  const Vec<T> relativePosition = otherPosition - position;
  const Vec<T> relativeVelocity = velocity - otherVelocity;
  const T distSq = absSq(relativePosition);
  const T combinedRadius = radius + otherRadius;
  const T combinedRadiusSq = sqr(combinedRadius);
  OrcaLine<T> line;
  if (distSq > combinedRadiusSq) {  // no collision
    const Vec<T> w = relativeVelocity - invTimeHorizon * relativePosition;
    const T wLengthSq = absSq(w);
    const T dotProduct1 = dot(w, relativePosition);
    if (dotProduct1 < T(0) && sqr(dotProduct1) > combinedRadiusSq * wLengthSq) {
      // Project on the cut-off circle.
      const T wLength = std::sqrt(wLengthSq);
      const Vec<T> unitW = w / wLength;
      line.direction = Vec<T>{unitW.y, -unitW.x};
      line.u = (combinedRadius * invTimeHorizon - wLength) * unitW;
    } else {
      // Project on the legs.
      const T leg = std::sqrt(distSq - combinedRadiusSq);
      const Vec<T> rp = relativePosition;
      if (det(relativePosition, w) > T(0)) {  // left leg
        line.direction = Vec<T>{rp.x * leg - rp.y * combinedRadius,
                                rp.x * combinedRadius + rp.y * leg} / distSq;
      } else {  // right leg
        line.direction = -Vec<T>{rp.x * leg + rp.y * combinedRadius,
                                 -rp.x * combinedRadius + rp.y * leg} / distSq;
      }
      const T dotProduct2 = dot(relativeVelocity, line.direction);
      line.u = dotProduct2 * line.direction - relativeVelocity;
    }
  } else {  // collision: project on the cut-off circle of time timeStep
    const Vec<T> w = relativeVelocity - invTimeStep * relativePosition;
    const T wLength = std::sqrt(absSq(w));
    const Vec<T> unitW = w / wLength;
    line.direction = Vec<T>{unitW.y, -unitW.x};
    line.u = (combinedRadius * invTimeStep - wLength) * unitW;
  }
  return line;
}

// The raw inputs of one call ([S, N, ...] contiguous) and the output.
template <typename T>
struct Problem {
  int64_t n;
  const T *pos, *vel, *pref, *radius, *speed;  // [S, N, 2] or [S, N]
  const T *neighborDist, *timeHorizon, *timeStep;  // [S]
  const int64_t* maxNeighbors;  // [S]
  const bool* mask;  // [S, N]
  T* out;  // [S, N, 2]
};

// Per-thread scratch, allocated once per call (never per agent).
template <typename T>
struct Workspace {
  std::vector<Neighbor<T>> neighbors, candidates;
  std::vector<Line<T>> lines, proj;

  explicit Workspace(int64_t cap) {
    const int64_t slots = std::max(cap, kStackLines);
    neighbors.resize(slots);
    candidates.resize(kStackLines);
    lines.resize(slots);
    proj.resize(slots);
  }
};

// New velocities of the flat agents [begin, end): RVO2's computeNeighbors and
// computeNewVelocity for each.
template <typename T>
void solveAgents(const Problem<T>& p, int64_t begin, int64_t end, Workspace<T>& ws) {
  const int64_t n = p.n;
  Line<T>* lines = ws.lines.data();
  for (int64_t a = begin; a < end; ++a) {
    const int64_t s = a / n;
    const int64_t i = a - s * n;
    const int64_t base = s * n;
    if (!p.mask[a]) {
      p.out[2 * a] = p.out[2 * a + 1] = T(0);
      continue;
    }
    const Vec2Array<T> pos{p.pos + 2 * base}, vel{p.vel + 2 * base};
    const T* radius = p.radius + base;
    const int64_t count = computeNeighbors(pos, p.mask + base, n, i,
                                           std::min(p.maxNeighbors[s], n - 1),
                                           p.neighborDist[s], ws.neighbors.data(),
                                           ws.candidates.data());
    // As RVO2: invTimeHorizon = 1.0f / timeHorizon_, invTimeStep = 1.0f / timeStep_.
    const T invTimeHorizon = T(1) / p.timeHorizon[s];
    const T invTimeStep = T(1) / p.timeStep[s];
    for (int64_t k = 0; k < count; ++k) {
      const int64_t o = ws.neighbors[k].index;
      const OrcaLine<T> line = computeOrcaLine(pos[i], vel[i], radius[i], pos[o], vel[o],
                                               radius[o], invTimeHorizon, invTimeStep);
      lines[k] = Line<T>{vel[i] + T(0.5) * line.u, line.direction};  // line.point = ...
    }
    const Vec<T> prefVelocity{p.pref[2 * a], p.pref[2 * a + 1]};
    Vec<T> result;
    const int64_t lineFail = linearProgram2(lines, count, p.speed[a], prefVelocity, false, result);
    if (lineFail < count) {
      linearProgram3(lines, count, lineFail, p.speed[a], result, ws.proj.data());
    }
    p.out[2 * a] = result.x;
    p.out[2 * a + 1] = result.y;
  }
}

// ---- torch binding ----

template <typename T>
void orcaKernel(const at::Tensor& pos, const at::Tensor& vel, const at::Tensor& pref,
                const at::Tensor& radius, const at::Tensor& speed, const at::Tensor& nd,
                const at::Tensor& mn, const at::Tensor& th, const at::Tensor& dt,
                const at::Tensor& mask, at::Tensor& out) {
  const Problem<T> p{pos.size(1), pos.const_data_ptr<T>(), vel.const_data_ptr<T>(),
                     pref.const_data_ptr<T>(), radius.const_data_ptr<T>(),
                     speed.const_data_ptr<T>(), nd.const_data_ptr<T>(), th.const_data_ptr<T>(),
                     dt.const_data_ptr<T>(), mn.const_data_ptr<int64_t>(),
                     mask.const_data_ptr<bool>(), out.mutable_data_ptr<T>()};
  const int64_t total = pos.size(0) * p.n;
  int64_t cap = 0;
  for (int64_t s = 0; s < pos.size(0); ++s) {
    cap = std::max(cap, std::min(p.maxNeighbors[s], p.n - 1));
  }
  // Work is handed out in chunks of kChunk agents from a shared counter rather than split
  // statically: on shared cores a thread that starts late then simply takes fewer chunks (and
  // crowded agents cost more than lone ones). Below kParallel agents (~1 ms at ~0.4 us each) a
  // single thread runs: the fork/join is cheap on idle cores, but on busy ones waiting for a
  // descheduled worker costs milliseconds.
  constexpr int64_t kChunk = 64;
  constexpr int64_t kParallel = 2048;
  const int64_t chunks = (total + kChunk - 1) / kChunk;
  std::atomic<int64_t> next{0};
  at::parallel_for(0, chunks, kParallel / kChunk, [&](int64_t, int64_t) {
    Workspace<T> ws(cap);  // once per thread
    for (int64_t c = next++; c < chunks; c = next++) {
      solveAgents(p, c * kChunk, std::min(total, (c + 1) * kChunk), ws);
    }
  });
}

at::Tensor orcaVelocities(const at::Tensor& pos, const at::Tensor& vel, const at::Tensor& pref,
                          const at::Tensor& radius, const at::Tensor& max_speed,
                          const at::Tensor& neighbor_dist, const at::Tensor& max_neighbors,
                          const at::Tensor& time_horizon, const at::Tensor& dt,
                          const at::Tensor& mask) {
  TORCH_CHECK(pos.dim() == 3 && pos.size(2) == 2, "pos must be [S, N, 2]");
  const int64_t s = pos.size(0), n = pos.size(1);
  const auto dtype = pos.scalar_type();
  TORCH_CHECK(dtype == at::kFloat || dtype == at::kDouble, "float32 or float64 required");
  const auto check = &crowdrl::checkTensor;
  check(pos, "pos", {s, n, 2}, dtype);
  check(vel, "vel", {s, n, 2}, dtype);
  check(pref, "pref_vel", {s, n, 2}, dtype);
  check(radius, "radius", {s, n}, dtype);
  check(max_speed, "max_speed", {s, n}, dtype);
  check(neighbor_dist, "neighbor_dist", {s}, dtype);
  check(max_neighbors, "max_neighbors", {s}, at::kLong);
  check(time_horizon, "time_horizon", {s}, dtype);
  check(dt, "dt", {s}, dtype);
  check(mask, "mask", {s, n}, at::kBool);
  at::Tensor out = at::empty_like(pos);
  if (dtype == at::kFloat) {
    orcaKernel<float>(pos, vel, pref, radius, max_speed, neighbor_dist, max_neighbors,
                      time_horizon, dt, mask, out);
  } else {
    orcaKernel<double>(pos, vel, pref, radius, max_speed, neighbor_dist, max_neighbors,
                       time_horizon, dt, mask, out);
  }
  return out;
}

}  // namespace

TORCH_LIBRARY(crowdrl, m) {
  m.def(
      "orca_velocities(Tensor pos, Tensor vel, Tensor pref_vel, Tensor radius, "
      "Tensor max_speed, Tensor neighbor_dist, Tensor max_neighbors, Tensor time_horizon, "
      "Tensor dt, Tensor mask) -> Tensor");
}

TORCH_LIBRARY_IMPL(crowdrl, CPU, m) { m.impl("orca_velocities", &orcaVelocities); }
