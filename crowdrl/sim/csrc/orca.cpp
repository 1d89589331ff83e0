// Native CPU backend of crowdrl.sim.orca: RVO2 2.0's ORCA, with static obstacles optionally.
//
// A line-by-line port of RVO2's Agent::computeNeighbors (brute force over the agents of the same
// batch element instead of the kd-tree; the kept set is the same; obstacle neighbours through
// RVO2's obstacle kd-tree, built on the host by crowdrl.sim.orca_obstacles.process_obstacles),
// Agent::computeNewVelocity (obstacle lines first, then agent lines) and linearProgram1/2/3. Every expression is evaluated in the same order and in
// the same precision as RVO2: float inputs compute in float like RVO2's Vector2 (so the results
// can be bit-identical to RVO2's), double inputs in double. Build without -ffast-math and with
// -ffp-contract=off: reassociation or fused multiply-adds would change the rounding.
//
// op crowdrl::orca_velocities(pos [S,N,2], vel [S,N,2], pref_vel [S,N,2], radius [S,N],
//     max_speed [S,N], neighbor_dist [S], max_neighbors [S] int64, time_horizon [S], dt [S],
//     mask [S,N] bool) -> new_vel [S,N,2]; all contiguous CPU tensors of one float dtype (except
//     max_neighbors and mask). Masked agents are no one's neighbour and get zero velocity.
// op crowdrl::orca_velocities_obst(the same ..., time_horizon_obst [S], edge_f [S,E,10],
//     edge_i [S,E,4] int64, root [S] int64) -> new_vel [S,N,2]: with RVO2's processed
//     obstacles (layout: crowdrl.sim.orca_obstacles.RVOObstacles).
// op crowdrl::process_obstacles(vertices [S,P,V,2], counts [S,P] int64) -> (edge_f, edge_i,
//     root, count, path, side, size): RVO2's addObstacle for each polygon then processObstacles (the
//     obstacle kd-tree with its edge splits), per batch element; the twin of the Python
//     reference crowdrl.sim.orca_obstacles._process_one.

#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/empty_like.h>
#include <torch/library.h>

#include "../../csrc/tensor_checks.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <limits>
#include <tuple>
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

// The first numObstLines lines (obstacles) are kept as they are in every projected program;
// projLines is scratch for up to numLines lines.
template <typename T>
void linearProgram3(const Line<T>* lines, int64_t numLines, int64_t numObstLines,
                    int64_t beginLine, T radius, Vec<T>& result, Line<T>* projLines) {
  T distance = T(0);
  for (int64_t i = beginLine; i < numLines; ++i) {
    const Line<T>& li = lines[i];
    if (det(li.direction, li.point - result) <= distance) {
      continue;  // result satisfies constraint i (within the current distance)
    }
    int64_t numProj = numObstLines;
    std::copy(lines, lines + numObstLines, projLines);
    for (int64_t j = numObstLines; j < i; ++j) {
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

// RVO2's processed obstacles of one batch element: edge e runs from obstacle o = e to o->next_.
template <typename T>
struct Edges {
  const T* f;  // [E, 10]: point, next point, direction, next direction, previous direction
  const int64_t* i;  // [E, 4]: convex, next convex, left child, right child (-1: none)
  int64_t root;
  Vec<T> p1(int64_t e) const { return {f[10 * e], f[10 * e + 1]}; }
  Vec<T> p2(int64_t e) const { return {f[10 * e + 2], f[10 * e + 3]}; }
  Vec<T> dir(int64_t e) const { return {f[10 * e + 4], f[10 * e + 5]}; }
  Vec<T> nextDir(int64_t e) const { return {f[10 * e + 6], f[10 * e + 7]}; }
  Vec<T> prevDir(int64_t e) const { return {f[10 * e + 8], f[10 * e + 9]}; }
  bool convex(int64_t e) const { return i[4 * e] != 0; }
  bool nextConvex(int64_t e) const { return i[4 * e + 1] != 0; }
};

// RVO2's leftOf(a, b, c) = det(a - c, b - a) and distSqPointLineSegment(a, b, c).
template <typename T>
inline T leftOf(Vec<T> a, Vec<T> b, Vec<T> c) { return det(a - c, b - a); }
template <typename T>
inline T distSqPointLineSegment(Vec<T> a, Vec<T> b, Vec<T> c) {
  const T r = dot(c - a, b - a) / absSq(b - a);
  if (r < T(0)) return absSq(c - a);
  if (r > T(1)) return absSq(c - b);
  return absSq(c - (a + r * (b - a)));
}

// KdTree::queryObstacleTreeRecursive + Agent::insertObstacleNeighbor: out (by increasing
// squared distance, ties in traversal order) gets the edges facing `position` within range.
template <typename T>
void queryObstacles(const Edges<T>& ob, int64_t node, Vec<T> position, T rangeSq,
                    Neighbor<T>* out, int64_t& count) {
  if (node < 0) return;
  const Vec<T> a = ob.p1(node), b = ob.p2(node);
  const T agentLeftOfLine = leftOf(a, b, position);
  const int64_t nearChild = ob.i[4 * node + (agentLeftOfLine >= T(0) ? 2 : 3)];
  const int64_t farChild = ob.i[4 * node + (agentLeftOfLine >= T(0) ? 3 : 2)];
  queryObstacles(ob, nearChild, position, rangeSq, out, count);
  const T distSqLine = sqr(agentLeftOfLine) / absSq(b - a);
  if (distSqLine < rangeSq) {
    if (agentLeftOfLine < T(0)) {  // the agent is on the right side: it sees the edge
      const T distSq = distSqPointLineSegment(a, b, position);
      if (distSq < rangeSq) {
        int64_t i = count++;
        while (i != 0 && distSq < out[i - 1].dist_sq) {
          out[i] = out[i - 1];
          --i;
        }
        out[i] = Neighbor<T>{distSq, node};
      }
    }
    queryObstacles(ob, farChild, position, rangeSq, out, count);
  }
}

// computeNewVelocity's obstacle loop: appends the obstacle ORCA lines of the agent at
// (position, velocity, radius) for its obstacle neighbours (in order); returns their number.
template <typename T>
int64_t obstacleLines(const Edges<T>& ob, const Neighbor<T>* neighbors, int64_t numNeighbors,
                      Vec<T> position, Vec<T> velocity, T radius, T invTimeHorizonObst,
                      Line<T>* lines) {
  int64_t numLines = 0;
  const T inf = std::numeric_limits<T>::infinity();
  for (int64_t k = 0; k < numNeighbors; ++k) {
    const int64_t e = neighbors[k].index;
    // obstacle1 = the edge's start vertex, obstacle2 = its next vertex (as RVO2's pointers)
    Vec<T> point1 = ob.p1(e), point2 = ob.p2(e);
    bool convex1 = ob.convex(e), convex2 = ob.nextConvex(e);
    Vec<T> dir1 = ob.dir(e), dir2 = ob.nextDir(e), leftNeighborDir = ob.prevDir(e);
    const Vec<T> relativePosition1 = point1 - position;
    const Vec<T> relativePosition2 = point2 - position;
    bool alreadyCovered = false;
    for (int64_t j = 0; j < numLines; ++j) {
      if (det(invTimeHorizonObst * relativePosition1 - lines[j].point, lines[j].direction) -
                  invTimeHorizonObst * radius >= -kEpsilon<T> &&
          det(invTimeHorizonObst * relativePosition2 - lines[j].point, lines[j].direction) -
                  invTimeHorizonObst * radius >= -kEpsilon<T>) {
        alreadyCovered = true;
        break;
      }
    }
    if (alreadyCovered) continue;
    const T distSq1 = absSq(relativePosition1);
    const T distSq2 = absSq(relativePosition2);
    const T radiusSq = sqr(radius);
    const Vec<T> obstacleVector = point2 - point1;
    const T s = dot(-relativePosition1, obstacleVector) / absSq(obstacleVector);
    const T distSqLine = absSq(-relativePosition1 - s * obstacleVector);
    Line<T> line;
    if (s < T(0) && distSq1 <= radiusSq) {  // collision with the left vertex
      if (convex1) {
        lines[numLines++] = {{T(0), T(0)},
                             normalize(Vec<T>{-relativePosition1.y, relativePosition1.x})};
      }
      continue;
    }
    if (s > T(1) && distSq2 <= radiusSq) {  // collision with the right vertex
      if (convex2 && det(relativePosition2, dir2) >= T(0)) {
        lines[numLines++] = {{T(0), T(0)},
                             normalize(Vec<T>{-relativePosition2.y, relativePosition2.x})};
      }
      continue;
    }
    if (s >= T(0) && s < T(1) && distSqLine <= radiusSq) {  // collision with the segment
      lines[numLines++] = {{T(0), T(0)}, -dir1};
      continue;
    }
    // No collision: legs (both from one vertex when viewed obliquely).
    auto leftLeg = [&](Vec<T> rp, T distSq) {
      const T leg = std::sqrt(distSq - radiusSq);
      return Vec<T>{rp.x * leg - rp.y * radius, rp.x * radius + rp.y * leg} / distSq;
    };
    auto rightLeg = [&](Vec<T> rp, T distSq) {
      const T leg = std::sqrt(distSq - radiusSq);
      return Vec<T>{rp.x * leg + rp.y * radius, -rp.x * radius + rp.y * leg} / distSq;
    };
    Vec<T> leftLegDirection, rightLegDirection;
    bool same = false;  // obstacle1 == obstacle2
    if (s < T(0) && distSqLine <= radiusSq) {  // the left vertex defines the velocity obstacle
      if (!convex1) continue;
      same = true;  // obstacle2 = obstacle1
      point2 = point1;
      convex2 = convex1;
      dir2 = dir1;
      leftLegDirection = leftLeg(relativePosition1, distSq1);
      rightLegDirection = rightLeg(relativePosition1, distSq1);
    } else if (s > T(1) && distSqLine <= radiusSq) {  // ... the right vertex
      if (!convex2) continue;
      same = true;  // obstacle1 = obstacle2: its previous is the old obstacle1
      point1 = point2;
      convex1 = convex2;
      leftNeighborDir = dir1;
      dir1 = dir2;
      leftLegDirection = leftLeg(relativePosition2, distSq2);
      rightLegDirection = rightLeg(relativePosition2, distSq2);
    } else {
      leftLegDirection = convex1 ? leftLeg(relativePosition1, distSq1) : -dir1;
      rightLegDirection = convex2 ? rightLeg(relativePosition2, distSq2) : dir1;
    }
    // A leg never points into the neighbouring edge at a convex vertex: take that edge's
    // cut-off line instead ("foreign"; a velocity projected on it adds no constraint).
    bool isLeftLegForeign = false, isRightLegForeign = false;
    if (convex1 && det(leftLegDirection, -leftNeighborDir) >= T(0)) {
      leftLegDirection = -leftNeighborDir;
      isLeftLegForeign = true;
    }
    if (convex2 && det(rightLegDirection, dir2) <= T(0)) {
      rightLegDirection = dir2;
      isRightLegForeign = true;
    }
    const Vec<T> leftCutoff = invTimeHorizonObst * (point1 - position);
    const Vec<T> rightCutoff = invTimeHorizonObst * (point2 - position);
    const Vec<T> cutoffVector = rightCutoff - leftCutoff;
    const T t = same ? T(0.5) : dot(velocity - leftCutoff, cutoffVector) / absSq(cutoffVector);
    const T tLeft = dot(velocity - leftCutoff, leftLegDirection);
    const T tRight = dot(velocity - rightCutoff, rightLegDirection);
    const T ri = radius * invTimeHorizonObst;
    if ((t < T(0) && tLeft < T(0)) || (same && tLeft < T(0) && tRight < T(0))) {
      const Vec<T> unitW = normalize(velocity - leftCutoff);  // left cut-off circle
      lines[numLines++] = {leftCutoff + ri * unitW, Vec<T>{unitW.y, -unitW.x}};
      continue;
    }
    if (t > T(1) && tRight < T(0)) {
      const Vec<T> unitW = normalize(velocity - rightCutoff);  // right cut-off circle
      lines[numLines++] = {rightCutoff + ri * unitW, Vec<T>{unitW.y, -unitW.x}};
      continue;
    }
    const T distSqCutoff = (t < T(0) || t > T(1) || same)
                               ? inf : absSq(velocity - (leftCutoff + t * cutoffVector));
    const T distSqLeft = tLeft < T(0)
                             ? inf : absSq(velocity - (leftCutoff + tLeft * leftLegDirection));
    const T distSqRight = tRight < T(0)
                              ? inf : absSq(velocity - (rightCutoff + tRight * rightLegDirection));
    if (distSqCutoff <= distSqLeft && distSqCutoff <= distSqRight) {  // the cut-off line
      line.direction = -dir1;
      line.point = leftCutoff + ri * Vec<T>{-line.direction.y, line.direction.x};
    } else if (distSqLeft <= distSqRight) {  // the left leg
      if (isLeftLegForeign) continue;
      line.direction = leftLegDirection;
      line.point = leftCutoff + ri * Vec<T>{-line.direction.y, line.direction.x};
    } else {  // the right leg
      if (isRightLegForeign) continue;
      line.direction = -rightLegDirection;
      line.point = rightCutoff + ri * Vec<T>{-line.direction.y, line.direction.x};
    }
    lines[numLines++] = line;
  }
  return numLines;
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
  // obstacles (edgeF == nullptr: none): [S, E, 10], [S, E, 4], [S], [S]; timeHorizonObst [S]
  int64_t numEdges = 0;
  const T* edgeF = nullptr;
  const int64_t *edgeI = nullptr, *root = nullptr;
  const T* timeHorizonObst = nullptr;
};

// Per-thread scratch, allocated once per call (never per agent).
template <typename T>
struct Workspace {
  std::vector<Neighbor<T>> neighbors, candidates, obstacles;
  std::vector<Line<T>> lines, proj;

  Workspace(int64_t cap, int64_t numEdges) {
    const int64_t slots = std::max(cap, kStackLines);
    neighbors.resize(slots);
    candidates.resize(kStackLines);
    obstacles.resize(numEdges);
    lines.resize(slots + numEdges);
    proj.resize(slots + numEdges);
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
    int64_t numObst = 0;
    if (p.edgeF != nullptr && p.root[s] >= 0) {
      const Edges<T> ob{p.edgeF + 10 * p.numEdges * s, p.edgeI + 4 * p.numEdges * s, p.root[s]};
      const T range = p.timeHorizonObst[s] * p.speed[a] + radius[i];
      int64_t numNeighbors = 0;
      queryObstacles(ob, ob.root, pos[i], range * range, ws.obstacles.data(), numNeighbors);
      numObst = obstacleLines(ob, ws.obstacles.data(), numNeighbors, pos[i], vel[i], radius[i],
                              T(1) / p.timeHorizonObst[s], lines);
    }
    // As RVO2: invTimeHorizon = 1.0f / timeHorizon_, invTimeStep = 1.0f / timeStep_.
    const T invTimeHorizon = T(1) / p.timeHorizon[s];
    const T invTimeStep = T(1) / p.timeStep[s];
    for (int64_t k = 0; k < count; ++k) {
      const int64_t o = ws.neighbors[k].index;
      const OrcaLine<T> line = computeOrcaLine(pos[i], vel[i], radius[i], pos[o], vel[o],
                                               radius[o], invTimeHorizon, invTimeStep);
      lines[numObst + k] = Line<T>{vel[i] + T(0.5) * line.u, line.direction};  // line.point
    }
    const int64_t numLines = numObst + count;
    const Vec<T> prefVelocity{p.pref[2 * a], p.pref[2 * a + 1]};
    Vec<T> result;
    const int64_t lineFail = linearProgram2(lines, numLines, p.speed[a], prefVelocity, false,
                                            result);
    if (lineFail < numLines) {
      linearProgram3(lines, numLines, numObst, lineFail, p.speed[a], result, ws.proj.data());
    }
    p.out[2 * a] = result.x;
    p.out[2 * a + 1] = result.y;
  }
}

// ---- torch binding ----

// The obstacle tensors of orca_velocities_obst (all undefined: no obstacles).
struct ObstacleTensors {
  at::Tensor timeHorizonObst, edgeF, edgeI, root;
};

template <typename T>
void orcaKernel(const at::Tensor& pos, const at::Tensor& vel, const at::Tensor& pref,
                const at::Tensor& radius, const at::Tensor& speed, const at::Tensor& nd,
                const at::Tensor& mn, const at::Tensor& th, const at::Tensor& dt,
                const at::Tensor& mask, const ObstacleTensors& obst, at::Tensor& out) {
  Problem<T> p{pos.size(1), pos.const_data_ptr<T>(), vel.const_data_ptr<T>(),
               pref.const_data_ptr<T>(), radius.const_data_ptr<T>(),
               speed.const_data_ptr<T>(), nd.const_data_ptr<T>(), th.const_data_ptr<T>(),
               dt.const_data_ptr<T>(), mn.const_data_ptr<int64_t>(),
               mask.const_data_ptr<bool>(), out.mutable_data_ptr<T>()};
  if (obst.edgeF.defined()) {
    p.numEdges = obst.edgeF.size(1);
    p.edgeF = obst.edgeF.const_data_ptr<T>();
    p.edgeI = obst.edgeI.const_data_ptr<int64_t>();
    p.root = obst.root.const_data_ptr<int64_t>();
    p.timeHorizonObst = obst.timeHorizonObst.const_data_ptr<T>();
  }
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
    Workspace<T> ws(cap, p.numEdges);  // once per thread
    for (int64_t c = next++; c < chunks; c = next++) {
      solveAgents(p, c * kChunk, std::min(total, (c + 1) * kChunk), ws);
    }
  });
}

at::Tensor orcaImpl(const at::Tensor& pos, const at::Tensor& vel, const at::Tensor& pref,
                    const at::Tensor& radius, const at::Tensor& max_speed,
                    const at::Tensor& neighbor_dist, const at::Tensor& max_neighbors,
                    const at::Tensor& time_horizon, const at::Tensor& dt,
                    const at::Tensor& mask, const ObstacleTensors& obst) {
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
  if (obst.edgeF.defined()) {
    const int64_t e = obst.edgeF.size(1);
    check(obst.timeHorizonObst, "time_horizon_obst", {s}, dtype);
    check(obst.edgeF, "edge_f", {s, e, 10}, dtype);
    check(obst.edgeI, "edge_i", {s, e, 4}, at::kLong);
    check(obst.root, "root", {s}, at::kLong);
  }
  at::Tensor out = at::empty_like(pos);
  if (dtype == at::kFloat) {
    orcaKernel<float>(pos, vel, pref, radius, max_speed, neighbor_dist, max_neighbors,
                      time_horizon, dt, mask, obst, out);
  } else {
    orcaKernel<double>(pos, vel, pref, radius, max_speed, neighbor_dist, max_neighbors,
                       time_horizon, dt, mask, obst, out);
  }
  return out;
}

at::Tensor orcaVelocities(const at::Tensor& pos, const at::Tensor& vel, const at::Tensor& pref,
                          const at::Tensor& radius, const at::Tensor& max_speed,
                          const at::Tensor& neighbor_dist, const at::Tensor& max_neighbors,
                          const at::Tensor& time_horizon, const at::Tensor& dt,
                          const at::Tensor& mask) {
  return orcaImpl(pos, vel, pref, radius, max_speed, neighbor_dist, max_neighbors, time_horizon,
                  dt, mask, ObstacleTensors{});
}

at::Tensor orcaVelocitiesObst(const at::Tensor& pos, const at::Tensor& vel,
                              const at::Tensor& pref, const at::Tensor& radius,
                              const at::Tensor& max_speed, const at::Tensor& neighbor_dist,
                              const at::Tensor& max_neighbors, const at::Tensor& time_horizon,
                              const at::Tensor& dt, const at::Tensor& mask,
                              const at::Tensor& time_horizon_obst, const at::Tensor& edge_f,
                              const at::Tensor& edge_i, const at::Tensor& root) {
  TORCH_CHECK(edge_f.dim() == 3, "edge_f must be [S, E, 10]");
  return orcaImpl(pos, vel, pref, radius, max_speed, neighbor_dist, max_neighbors, time_horizon,
                  dt, mask, ObstacleTensors{time_horizon_obst, edge_f, edge_i, root});
}

// ---- RVO2's processObstacles (addObstacle + buildObstacleTree) ----

// RVO2's obstacle list of one batch element while the tree is built (vertex = edge to next).
template <typename T>
struct ObstacleBuild {
  std::vector<Vec<T>> point, unitDir;
  std::vector<int64_t> next, prev, left, right;
  std::vector<uint8_t> convex;

  // RVOSimulator::addObstacle
  void add(const T* v, int64_t n) {
    const int64_t base = static_cast<int64_t>(point.size());
    for (int64_t i = 0; i < n; ++i) {
      const int64_t j = i + 1 < n ? i + 1 : 0, h = i > 0 ? i - 1 : n - 1;
      const Vec<T> vi{v[2 * i], v[2 * i + 1]}, vj{v[2 * j], v[2 * j + 1]};
      const Vec<T> vh{v[2 * h], v[2 * h + 1]};
      point.push_back(vi);
      next.push_back(base + j);
      prev.push_back(base + h);
      unitDir.push_back(normalize(vj - vi));
      convex.push_back(n == 2 || leftOf(vh, vi, vj) >= T(0));
    }
  }

  // KdTree::buildObstacleTreeRecursive: returns the node (an obstacle id) or -1.
  int64_t build(const std::vector<int64_t>& ids) {
    if (ids.empty()) return -1;
    const int64_t m = static_cast<int64_t>(ids.size());
    const T eps = kEpsilon<T>;
    int64_t best = 0;
    std::pair<int64_t, int64_t> bestKey{m, m};
    for (int64_t i = 0; i < m; ++i) {
      const Vec<T> a = point[ids[i]], b = point[next[ids[i]]];
      int64_t leftSize = 0, rightSize = 0;
      for (int64_t j = 0; j < m; ++j) {
        if (i == j) continue;
        const T l1 = leftOf(a, b, point[ids[j]]), l2 = leftOf(a, b, point[next[ids[j]]]);
        if (l1 >= -eps && l2 >= -eps) {
          ++leftSize;
        } else if (l1 <= eps && l2 <= eps) {
          ++rightSize;
        } else {
          ++leftSize;
          ++rightSize;
        }
      }
      const std::pair<int64_t, int64_t> key{std::max(leftSize, rightSize),
                                            std::min(leftSize, rightSize)};
      if (key < bestKey) {
        bestKey = key;
        best = i;
      }
    }
    const int64_t node = ids[best];
    const Vec<T> a = point[node], b = point[next[node]];
    std::vector<int64_t> lefts, rights;
    for (int64_t j = 0; j < m; ++j) {
      if (j == best) continue;
      const int64_t oj = ids[j], j2 = next[oj];
      const Vec<T> p1 = point[oj], p2 = point[j2];
      const T l1 = leftOf(a, b, p1), l2 = leftOf(a, b, p2);
      if (l1 >= -eps && l2 >= -eps) {
        lefts.push_back(oj);
      } else if (l1 <= eps && l2 <= eps) {
        rights.push_back(oj);
      } else {  // split edge j where it crosses the line through the node's edge
        const T t = det(b - a, p1 - a) / det(b - a, p1 - p2);
        const int64_t added = static_cast<int64_t>(point.size());
        point.push_back(p1 + t * (p2 - p1));
        prev.push_back(oj);
        next.push_back(j2);
        convex.push_back(1);
        unitDir.push_back(unitDir[oj]);
        next[oj] = added;
        prev[j2] = added;
        (l1 > T(0) ? lefts : rights).push_back(oj);
        (l1 > T(0) ? rights : lefts).push_back(added);
      }
    }
    left.resize(point.size(), -1);
    right.resize(point.size(), -1);
    const int64_t l = build(lefts);
    const int64_t r = build(rights);
    left.resize(point.size(), -1);
    right.resize(point.size(), -1);
    left[node] = l;
    right[node] = r;
    return node;
  }

  // For the torch twin: each node's ancestors from the root (node, 1: via its left subtree,
  // 2: right) and its subtree sizes.
  std::vector<std::vector<std::pair<int64_t, int8_t>>> paths;
  std::vector<std::pair<int64_t, int64_t>> sizes;

  int64_t walk(int64_t node, std::vector<std::pair<int64_t, int8_t>>& path) {
    if (node < 0) return 0;
    paths[node] = path;
    path.emplace_back(node, int8_t(1));
    const int64_t sl = walk(left[node], path);
    path.back().second = 2;
    const int64_t sr = walk(right[node], path);
    path.pop_back();
    sizes[node] = {sl, sr};
    return sl + sr + 1;
  }
};

// ~5 us per layout: below this many layouts (~1 ms) one thread runs (see orcaKernel).
constexpr int64_t kProcessGrain = 256;

template <typename T>
std::vector<at::Tensor> processKernel(const at::Tensor& verts, const at::Tensor& counts) {
  const int64_t s = verts.size(0), p = verts.size(1), v = verts.size(2);
  const T* vp = verts.const_data_ptr<T>();
  const int64_t* cp = counts.const_data_ptr<int64_t>();
  std::vector<ObstacleBuild<T>> envs(s);
  std::vector<int64_t> roots(s, -1);
  at::parallel_for(0, s, kProcessGrain, [&](int64_t s0, int64_t s1) {
    for (int64_t b = s0; b < s1; ++b) {
      for (int64_t q = 0; q < p; ++q) {
        const int64_t n = cp[b * p + q];
        if (n > 0) envs[b].add(vp + 2 * v * (b * p + q), n);
      }
      std::vector<int64_t> ids(envs[b].point.size());
      for (size_t i = 0; i < ids.size(); ++i) ids[i] = static_cast<int64_t>(i);
      roots[b] = envs[b].build(ids);
      envs[b].paths.resize(envs[b].point.size());
      envs[b].sizes.resize(envs[b].point.size());
      std::vector<std::pair<int64_t, int8_t>> path;
      envs[b].walk(roots[b], path);
    }
  });
  int64_t e = 1, depth = 1;
  for (const auto& env : envs) {
    e = std::max<int64_t>(e, env.point.size());
    for (const auto& path : env.paths) depth = std::max<int64_t>(depth, path.size());
  }
  const auto fopt = verts.options();
  const auto lopt = counts.options();
  // at::empty + a serial fill: at::zeros / at::full fill large tensors on the thread pool,
  // which costs milliseconds on busy cores
  at::Tensor edgeF = at::empty({s, e, 10}, fopt);
  at::Tensor edgeI = at::empty({s, e, 4}, lopt);
  at::Tensor root = at::empty({s}, lopt), numEdges = at::empty({s}, lopt);
  at::Tensor pathT = at::empty({s, e, depth}, lopt);
  at::Tensor sideT = at::empty({s, e, depth}, lopt.dtype(at::kChar));
  at::Tensor size = at::empty({s, e, 2}, lopt);
  T* f = edgeF.mutable_data_ptr<T>();
  int64_t* ii = edgeI.mutable_data_ptr<int64_t>();
  int64_t* pp = pathT.mutable_data_ptr<int64_t>();
  int8_t* sdp = sideT.mutable_data_ptr<int8_t>();
  int64_t* sp = size.mutable_data_ptr<int64_t>();
  std::fill(f, f + s * e * 10, T(0));
  std::fill(ii, ii + s * e * 4, int64_t(-1));
  std::fill(pp, pp + s * e * depth, int64_t(0));
  std::fill(sdp, sdp + s * e * depth, int8_t(0));
  std::fill(sp, sp + s * e * 2, int64_t(0));
  at::parallel_for(0, s, kProcessGrain, [&](int64_t s0, int64_t s1) {
    for (int64_t b = s0; b < s1; ++b) {
      const ObstacleBuild<T>& env = envs[b];
      const int64_t m = static_cast<int64_t>(env.point.size());
      root.mutable_data_ptr<int64_t>()[b] = roots[b];
      numEdges.mutable_data_ptr<int64_t>()[b] = m;
      for (int64_t o = 0; o < e; ++o) {
        int64_t* row = ii + 4 * (b * e + o);
        row[0] = row[1] = 0;
        if (o >= m) continue;
        const int64_t q = env.next[o];
        const Vec<T> vals[5] = {env.point[o], env.point[q], env.unitDir[o], env.unitDir[q],
                                env.unitDir[env.prev[o]]};
        for (int k = 0; k < 5; ++k) {
          f[10 * (b * e + o) + 2 * k] = vals[k].x;
          f[10 * (b * e + o) + 2 * k + 1] = vals[k].y;
        }
        row[0] = env.convex[o];
        row[1] = env.convex[q];
        row[2] = env.left[o];
        row[3] = env.right[o];
        for (size_t d = 0; d < env.paths[o].size(); ++d) {
          pp[(b * e + o) * depth + d] = env.paths[o][d].first;
          sdp[(b * e + o) * depth + d] = env.paths[o][d].second;
        }
        sp[2 * (b * e + o)] = env.sizes[o].first;
        sp[2 * (b * e + o) + 1] = env.sizes[o].second;
      }
    }
  });
  return {edgeF, edgeI, root, numEdges, pathT, sideT, size};
}

std::vector<at::Tensor> processObstacles(const at::Tensor& verts, const at::Tensor& counts) {
  TORCH_CHECK(verts.dim() == 4 && verts.size(3) == 2, "vertices must be [S, P, V, 2]");
  const auto dtype = verts.scalar_type();
  TORCH_CHECK(dtype == at::kFloat || dtype == at::kDouble, "float32 or float64 required");
  crowdrl::checkTensor(verts, "vertices", {verts.size(0), verts.size(1), verts.size(2), 2},
                       dtype);
  crowdrl::checkTensor(counts, "counts", {verts.size(0), verts.size(1)}, at::kLong);
  return dtype == at::kFloat ? processKernel<float>(verts, counts)
                             : processKernel<double>(verts, counts);
}

}  // namespace

TORCH_LIBRARY(crowdrl, m) {
  m.def(
      "orca_velocities(Tensor pos, Tensor vel, Tensor pref_vel, Tensor radius, "
      "Tensor max_speed, Tensor neighbor_dist, Tensor max_neighbors, Tensor time_horizon, "
      "Tensor dt, Tensor mask) -> Tensor");
  m.def(
      "orca_velocities_obst(Tensor pos, Tensor vel, Tensor pref_vel, Tensor radius, "
      "Tensor max_speed, Tensor neighbor_dist, Tensor max_neighbors, Tensor time_horizon, "
      "Tensor dt, Tensor mask, Tensor time_horizon_obst, Tensor edge_f, Tensor edge_i, "
      "Tensor root) -> Tensor");
  m.def("process_obstacles(Tensor vertices, Tensor counts) -> Tensor[]");
}

TORCH_LIBRARY_IMPL(crowdrl, CPU, m) {
  m.impl("orca_velocities", &orcaVelocities);
  m.impl("orca_velocities_obst", &orcaVelocitiesObst);
  m.impl("process_obstacles", &processObstacles);
}
