// Shared by crowdrl's obstacle kernels (the social force's wall term, the lidar and line of
// sight): the edges of one batch element's polygons, in the layout of crowdrl.sim.obstacles.
#pragma once

#include <cstdint>

namespace crowdrl::poly {

// Polygon i of p has counts[i] vertices (x, y pairs) at verts + 2 * v * i: 0 = padding (no
// polygon), 2 = a wall segment (one edge), >= 3 = a closed polygon (edge k from vertex k to
// k + 1, the last one back to vertex 0); crowdrl.sim.obstacles refuses other counts. Calls
// edge(ax, ay, ex, ey) for each edge of the polygons in order (its start and direction), then
// polygon(vt, nv, first, end) after each polygon's edges (its vertices and its edges' range);
// returns the number of edges.
template <typename T, typename Edge, typename Polygon>
inline int64_t forEachEdge(const T* verts, const int64_t* counts, int64_t p, int64_t v,
                           Edge&& edge, Polygon&& polygon) {
  int64_t k = 0;
  for (int64_t i = 0; i < p; ++i) {
    const int64_t nv = counts[i];
    const int64_t ne = nv == 2 ? 1 : (nv >= 3 ? nv : 0);
    if (ne == 0) continue;
    const T* vt = verts + 2 * v * i;
    const int64_t first = k;
    for (int64_t e = 0; e < ne; ++e, ++k) {
      const int64_t f = e + 1 < nv ? e + 1 : 0;
      edge(vt[2 * e], vt[2 * e + 1], vt[2 * f] - vt[2 * e], vt[2 * f + 1] - vt[2 * e + 1]);
    }
    polygon(vt, nv, first, k);
  }
  return k;
}

}  // namespace crowdrl::poly
