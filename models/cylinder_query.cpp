// The cylinder query of the grasp network's grouping (models/grouping.py, pointnet2's
// CylinderQuery), every radius of MrCG in one pass; built with kernel_map_conv.cpp into one
// library by models/native_conv.py. The torch path materialises every seed's frame of every
// point, (M, N) x 3 planes, and a top-k per radius; this loop stops at the first nsample
// members.
#include <cstdint>

namespace {
constexpr int64_t kMaxRadii = 8;  // models/native_conv.py MAX_RADII
}  // namespace

// For each seed (b, m) and each radius r (ascending),
// the first nsample points n (index order) with q = R^T (p_n - c) inside the cylinder,
// q_y^2 + q_z^2 < radius2[r] and hmin < q_x < hmax, into idx (R, B, M, nsample) int64, and
// their q / radii[r] into grouped (R, B, M, nsample, 3). A short group repeats its first
// member, an empty one the point center_index[b, m]. q_j = R_j . p - R_j . c, the order of
// the torch path's batched products. Every smaller radius's cylinder lies in the larger ones,
// so the scan stops when the smallest is full.
extern "C" void graspd_cylinder_query(const float* xyz, int64_t num_batches, int64_t n, const float* centers,
                                      const float* rot, int64_t m, const float* radii, const float* radius2,
                                      int64_t num_radii, float hmin, float hmax, int64_t nsample,
                                      const int64_t* center_index, int64_t* idx, float* grouped,
                                      int num_threads) {
#pragma omp parallel for schedule(static) num_threads(num_threads)
  for (int64_t bm = 0; bm < num_batches * m; ++bm) {
    const float* points = xyz + (bm / m) * n * 3;
    const float* c = centers + bm * 3;
    const float* r = rot + bm * 9;  // row-major 3 x 3; column j is axis j
    float rc[3];
    for (int j = 0; j < 3; ++j) rc[j] = r[j] * c[0] + r[3 + j] * c[1] + r[6 + j] * c[2];
    auto frame = [&](int64_t p, float* q) {
      const float* x = points + p * 3;
      for (int j = 0; j < 3; ++j) q[j] = (r[j] * x[0] + r[3 + j] * x[1] + r[6 + j] * x[2]) - rc[j];
    };
    int64_t count[kMaxRadii] = {};
    for (int64_t p = 0; p < n && count[0] < nsample; ++p) {
      float q[3];
      frame(p, q);
      if (!(q[0] > hmin && q[0] < hmax)) continue;
      const float d2 = q[1] * q[1] + q[2] * q[2];
      for (int64_t k = num_radii - 1; k >= 0 && d2 < radius2[k]; --k) {
        if (count[k] == nsample) continue;
        const int64_t slot = (k * num_batches * m + bm) * nsample + count[k]++;
        idx[slot] = p;
        for (int j = 0; j < 3; ++j) grouped[slot * 3 + j] = q[j] / radii[k];
      }
    }
    for (int64_t k = 0; k < num_radii; ++k) {
      const int64_t first = (k * num_batches * m + bm) * nsample;
      if (count[k] == 0) {  // the fill: the seed's own point
        float q[3];
        frame(center_index[bm], q);
        idx[first] = center_index[bm];
        for (int j = 0; j < 3; ++j) grouped[first * 3 + j] = q[j] / radii[k];
        count[k] = 1;
      }
      for (int64_t s = count[k]; s < nsample; ++s) {
        idx[first + s] = idx[first];
        for (int j = 0; j < 3; ++j) grouped[(first + s) * 3 + j] = grouped[first * 3 + j];
      }
    }
  }
}
