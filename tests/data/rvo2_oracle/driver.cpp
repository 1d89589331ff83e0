// Test-oracle driver (built against RVO2 2.0's sources by make_obstacle_collisions.py): one
// RVO2 doStep per case read from stdin, the chosen velocities written to stdout.
#include <cstdio>
#include <vector>
#include "RVOSimulator.h"
#include "Vector2.h"
int main() {
  int cases;
  if (scanf("%d", &cases) != 1) return 1;
  for (int c = 0; c < cases; ++c) {
    int n, p; float nd, th, tho, dt; int mn;
    scanf("%d %d %f %d %f %f %f", &n, &p, &nd, &mn, &th, &tho, &dt);
    RVO::RVOSimulator sim;
    sim.setTimeStep(dt);
    std::vector<RVO::Vector2> pref(n);
    for (int i = 0; i < n; ++i) {
      float px, py, vx, vy, fx, fy, r, s;
      scanf("%f %f %f %f %f %f %f %f", &px, &py, &vx, &vy, &fx, &fy, &r, &s);
      sim.addAgent(RVO::Vector2(px, py), nd, mn, th, tho, r, s, RVO::Vector2(vx, vy));
      pref[i] = RVO::Vector2(fx, fy);
    }
    for (int k = 0; k < p; ++k) {
      int nv; scanf("%d", &nv);
      std::vector<RVO::Vector2> verts(nv);
      for (int v = 0; v < nv; ++v) { float x, y; scanf("%f %f", &x, &y); verts[v] = RVO::Vector2(x, y); }
      sim.addObstacle(verts);
    }
    sim.processObstacles();
    for (int i = 0; i < n; ++i) sim.setAgentPrefVelocity(i, pref[i]);
    sim.doStep();
    for (int i = 0; i < n; ++i) {
      const RVO::Vector2 v = sim.getAgentVelocity(i);
      printf("%.9g %.9g\n", v.x(), v.y());
    }
  }
  return 0;
}
