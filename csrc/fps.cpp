// Farthest point sampling, exact, with a bounding-box tree that skips every
// subtree whose box is farther from the newly chosen point than the subtree's
// current largest running distance (such a subtree cannot change).
//
// Semantics (identical to a brute-force loop): start at index 0; running
// squared distances start at +inf; each step picks the point with the largest
// running minimum squared distance to the chosen set, the lowest index on exact
// ties. Once every running distance is 0 (fewer distinct points than npoint),
// the remaining slots repeat the last chosen index, as the authors' CUDA kernel
// does.
#include <immintrin.h>

#include <chrono>
#include <memory>

#include "common.h"
#include "kernels.h"

namespace regnet {
namespace {

constexpr int kLeafSize = 32;

struct Node {
  float lo[3], hi[3];
  float best;      // largest running distance inside the subtree
  int32_t arg;     // original index of that point (lowest on ties)
  int32_t begin, end;
  int32_t left, right;  // -1 for leaves
};

// Lower bound of the squared distance from p to the box; each term is rounded
// monotonically below the matching term of dist2(), so bound <= dist2 exactly.
inline float box_bound(const Node& n, float px, float py, float pz) {
  const float gx = std::max(0.0f, std::max(n.lo[0] - px, px - n.hi[0]));
  const float gy = std::max(0.0f, std::max(n.lo[1] - py, py - n.hi[1]));
  const float gz = std::max(0.0f, std::max(n.lo[2] - pz, pz - n.hi[2]));
  return gx * gx + gy * gy + gz * gz;
}

inline bool better(float d, int32_t i, float bd, int32_t bi) { return d > bd || (d == bd && i < bi); }

REGNET_SIMD_CLONES
float leaf_update(const float* __restrict x, const float* __restrict y, const float* __restrict z,
                  float* __restrict md, int32_t len, float px, float py, float pz) {
  float m = 0.0f;
  for (int32_t i = 0; i < len; ++i) {
    const float dx = x[i] - px, dy = y[i] - py, dz = z[i] - pz;
    const float d = dx * dx + dy * dy + dz * dz;
    const float v = d < md[i] ? d : md[i];
    md[i] = v;
    m = v > m ? v : m;
  }
  return m;
}

class FpsTree {
 public:
  // Builds the tree over the points xyz[subset[0..m)] (original indices):
  // points are ordered along a Morton (Z-order) curve by an O(m) radix sort;
  // a node is a run of points sharing a code prefix (an octree cell), split at
  // the next code bit until at most kLeafSize points remain; boxes are the
  // points' exact bounds, filled bottom-up.
  FpsTree(const float* xyz, const int32_t* subset, int64_t m) : xyz_(xyz) {
    float lo[3], hi[3];
    for (int d = 0; d < 3; ++d) { lo[d] = std::numeric_limits<float>::infinity(); hi[d] = -lo[d]; }
    for (int64_t s = 0; s < m; ++s)
      for (int d = 0; d < 3; ++d) {
        const float v = xyz[3 * int64_t(subset[s]) + d];
        lo[d] = std::min(lo[d], v);
        hi[d] = std::max(hi[d], v);
      }
    float scale[3];
    for (int d = 0; d < 3; ++d) scale[d] = hi[d] > lo[d] ? 1023.0f / (hi[d] - lo[d]) : 0.0f;
    std::vector<uint64_t> key(m), tmp(m);
    for (int64_t s = 0; s < m; ++s) {
      const int64_t i = subset[s];
      uint32_t code = 0;
      for (int d = 0; d < 3; ++d) {
        uint32_t q = uint32_t(std::min(1023.0f, std::max(0.0f, (xyz[3 * i + d] - lo[d]) * scale[d])));
        // spread 10 bits to every third bit
        q = (q | (q << 16)) & 0x030000FFu;
        q = (q | (q << 8)) & 0x0300F00Fu;
        q = (q | (q << 4)) & 0x030C30C3u;
        q = (q | (q << 2)) & 0x09249249u;
        code |= q << d;
      }
      key[s] = (uint64_t(code) << 32) | uint32_t(i);
    }
    // LSD radix sort on the 30-bit code (3 passes of 10 bits).
    for (int pass = 0; pass < 3; ++pass) {
      const int shift = 32 + 10 * pass;
      uint32_t hist[1025] = {0};
      for (int64_t s = 0; s < m; ++s) ++hist[((key[s] >> shift) & 1023u) + 1];
      for (int c = 0; c < 1024; ++c) hist[c + 1] += hist[c];
      for (int64_t s = 0; s < m; ++s) tmp[hist[(key[s] >> shift) & 1023u]++] = key[s];
      key.swap(tmp);
    }
    x_.resize(m); y_.resize(m); z_.resize(m); idx_.resize(m);
    md_.assign(m, std::numeric_limits<float>::infinity());
    nodes_.reserve(size_t(4 * (m / kLeafSize + 1) + 8));
    if (m > 0) build(key, 0, int32_t(m), 29);
  }

  bool empty() const { return nodes_.empty(); }
  const Node& root() const { return nodes_[0]; }

  // Lowers every running distance in subtree k with the new point p.
  void update(int32_t k, float px, float py, float pz) {
    Node& nd = nodes_[k];
    if (!(box_bound(nd, px, py, pz) < nd.best)) return;
    if (nd.left < 0) {
      const int32_t len = nd.end - nd.begin;
      const float m = leaf_update(&x_[nd.begin], &y_[nd.begin], &z_[nd.begin], &md_[nd.begin], len, px, py, pz);
      // Leaf points are stored in increasing original index: the first maximum wins.
      int32_t s = nd.begin;
      while (md_[s] != m) ++s;
      nd.best = m;
      nd.arg = idx_[s];
      return;
    }
    update(nd.left, px, py, pz);
    update(nd.right, px, py, pz);
    const Node& a = nodes_[nd.left];
    const Node& b = nodes_[nd.right];
    if (better(a.best, a.arg, b.best, b.arg)) { nd.best = a.best; nd.arg = a.arg; }
    else { nd.best = b.best; nd.arg = b.arg; }
  }

 private:
  // Node over the Morton-sorted keys [b, e) whose codes agree above `bit`.
  int32_t build(std::vector<uint64_t>& key, int32_t b, int32_t e, int bit) {
    int32_t split = -1;
    while (e - b > kLeafSize) {
      if (bit < 0) {  // identical codes: split by count
        split = b + (e - b) / 2;
        break;
      }
      const uint64_t mask = uint64_t(1) << (32 + bit);
      const auto it = std::partition_point(key.begin() + b, key.begin() + e, [mask](uint64_t k) { return !(k & mask); });
      const int32_t p = int32_t(it - key.begin());
      --bit;
      if (p > b && p < e) {
        split = p;
        break;
      }
    }
    const int32_t k = int32_t(nodes_.size());
    nodes_.push_back(Node{});
    Node nd{};
    nd.best = std::numeric_limits<float>::infinity();
    nd.left = nd.right = -1;
    nd.begin = b;
    nd.end = e;
    if (split >= 0) {
      const int32_t l = build(key, b, split, bit);
      const int32_t r = build(key, split, e, bit);
      nd.left = l;
      nd.right = r;
      for (int d = 0; d < 3; ++d) {
        nd.lo[d] = std::min(nodes_[l].lo[d], nodes_[r].lo[d]);
        nd.hi[d] = std::max(nodes_[l].hi[d], nodes_[r].hi[d]);
      }
      nd.arg = std::min(nodes_[l].arg, nodes_[r].arg);
    } else {
      std::sort(key.begin() + b, key.begin() + e, [](uint64_t a, uint64_t c) { return uint32_t(a) < uint32_t(c); });
      for (int d = 0; d < 3; ++d) { nd.lo[d] = std::numeric_limits<float>::infinity(); nd.hi[d] = -nd.lo[d]; }
      for (int32_t s = b; s < e; ++s) {
        const int64_t i = uint32_t(key[s]);
        idx_[s] = int32_t(i);
        const float px = xyz_[3 * i], py = xyz_[3 * i + 1], pz = xyz_[3 * i + 2];
        x_[s] = px; y_[s] = py; z_[s] = pz;
        nd.lo[0] = std::min(nd.lo[0], px); nd.hi[0] = std::max(nd.hi[0], px);
        nd.lo[1] = std::min(nd.lo[1], py); nd.hi[1] = std::max(nd.hi[1], py);
        nd.lo[2] = std::min(nd.lo[2], pz); nd.hi[2] = std::max(nd.hi[2], pz);
      }
      nd.arg = idx_[b];
    }
    nodes_[k] = nd;
    return k;
  }

  const float* xyz_;
  std::vector<Node> nodes_;
  std::vector<float> x_, y_, z_, md_;
  std::vector<int32_t> idx_;
};

inline void cpu_relax() { _mm_pause(); }

// One cloud, one thread.
void fps_serial(const float* xyz, int64_t n, int64_t npoint, int64_t* out) {
  std::vector<int32_t> all(n);
  for (int64_t i = 0; i < n; ++i) all[i] = int32_t(i);
  FpsTree tree(xyz, all.data(), n);
  int32_t cur = 0;
  out[0] = 0;
  for (int64_t s = 1; s < npoint; ++s) {
    tree.update(0, xyz[3 * cur], xyz[3 * cur + 1], xyz[3 * cur + 2]);
    const Node& root = tree.root();
    if (root.best > 0.0f) cur = root.arg;  // else: all remaining coincide; repeat the last index
    out[s] = cur;
  }
}

// One cloud, two threads. The points are dealt alternately (by index parity)
// into two trees that both cover the whole scene, so the work near each new
// point splits evenly. Per step each thread updates its tree, publishes its
// root, waits for the other's and picks the same winner (one handshake).
//
// If the partner is not running (the other core is busy with another process
// or a spinning thread pool), a wait would last a scheduler time slice. After
// kPatience the calling thread takes the partner's tree over, if the partner
// has not yet claimed that step (a compare-and-swap on `claim`), and finishes
// alone; the partner, detached, exits as soon as it runs again. It never
// touches the caller's buffers after losing a claim, and it shares only
// heap state that it co-owns.
void fps_two_threads(const float* xyz, int64_t n, int64_t npoint, int64_t* out) {
  struct alignas(64) Slot { float best; int32_t arg; };
  struct alignas(64) Counter { std::atomic<int64_t> v{-1}; };
  struct State {
    Slot slots[2][2];
    Counter done[2];
    std::atomic<int64_t> claim{-1};  // last step the partner started (0 = building its tree); kTaken once taken over
    std::unique_ptr<FpsTree> tree1;
  };
  constexpr int64_t kTaken = std::numeric_limits<int64_t>::max();
  constexpr auto kPatience = std::chrono::microseconds(200);
  auto st = std::make_shared<State>();
  std::vector<int32_t> part0, part1;
  part0.reserve(n / 2 + 1);
  part1.reserve(n / 2 + 1);
  for (int64_t i = 0; i < n; ++i) (i % 2 ? part1 : part0).push_back(int32_t(i));
  auto part1p = std::make_shared<std::vector<int32_t>>(std::move(part1));

  std::thread partner([st, xyz, npoint, part1p]() {
    int64_t expect = -1;
    if (!st->claim.compare_exchange_strong(expect, 0, std::memory_order_acq_rel)) return;
    st->tree1 = std::make_unique<FpsTree>(xyz, part1p->data(), int64_t(part1p->size()));
    st->done[1].v.store(0, std::memory_order_release);
    int32_t cur = 0;
    for (int64_t s = 1; s < npoint; ++s) {
      int64_t expect = s - 1;
      if (!st->claim.compare_exchange_strong(expect, s, std::memory_order_acq_rel)) return;  // taken over
      st->tree1->update(0, xyz[3 * cur], xyz[3 * cur + 1], xyz[3 * cur + 2]);
      st->slots[s & 1][1] = Slot{st->tree1->root().best, st->tree1->root().arg};
      st->done[1].v.store(s, std::memory_order_release);
      while (st->done[0].v.load(std::memory_order_acquire) < s) {
        if (st->claim.load(std::memory_order_acquire) == kTaken) return;
        cpu_relax();
      }
      const Slot& a = st->slots[s & 1][0];
      const Slot& b = st->slots[s & 1][1];
      const Slot& win = better(a.best, a.arg, b.best, b.arg) ? a : b;
      if (win.best > 0.0f) cur = win.arg;
    }
  });
  FpsTree tree0(xyz, part0.data(), int64_t(part0.size()));
  // Waits until the partner has finished step s; false if it had not started
  // it after kPatience and the step was taken over (then the caller does it).
  auto wait_partner = [&](int64_t s) {
    int spins = 0;
    auto t0 = std::chrono::steady_clock::now();
    while (st->done[1].v.load(std::memory_order_acquire) < s) {
      if (++spins % 512 == 0 && std::chrono::steady_clock::now() - t0 > kPatience) {
        int64_t expect = s - 1;
        if (st->claim.compare_exchange_strong(expect, kTaken, std::memory_order_acq_rel)) return false;
        t0 = std::chrono::steady_clock::now();  // it is inside step s: let it finish
      }
      cpu_relax();
    }
    return true;
  };
  bool alone = !wait_partner(0);
  if (alone) st->tree1 = std::make_unique<FpsTree>(xyz, part1p->data(), int64_t(part1p->size()));
  int32_t cur = 0;
  out[0] = 0;
  for (int64_t s = 1; s < npoint; ++s) {
    tree0.update(0, xyz[3 * cur], xyz[3 * cur + 1], xyz[3 * cur + 2]);
    const Slot a{tree0.root().best, tree0.root().arg};
    Slot b;
    if (!alone) {
      st->slots[s & 1][0] = a;
      st->done[0].v.store(s, std::memory_order_release);
      alone = !wait_partner(s);
      if (alone) {  // the partner never started step s: do it here
        st->tree1->update(0, xyz[3 * cur], xyz[3 * cur + 1], xyz[3 * cur + 2]);
        b = Slot{st->tree1->root().best, st->tree1->root().arg};
      } else {
        b = st->slots[s & 1][1];
      }
    } else {
      st->tree1->update(0, xyz[3 * cur], xyz[3 * cur + 1], xyz[3 * cur + 2]);
      b = Slot{st->tree1->root().best, st->tree1->root().arg};
    }
    const Slot& win = better(a.best, a.arg, b.best, b.arg) ? a : b;
    if (win.best > 0.0f) cur = win.arg;
    out[s] = cur;
  }
  if (alone) {
    partner.detach();  // exits on its own; it co-owns `st`
  } else {
    partner.join();    // it has finished its last step
  }
}

}  // namespace

void furthest_point_sample(const float* xyz, int64_t B, int64_t N, int64_t npoint, int64_t* out,
                           int num_threads) {
  // Validate every cloud up front (finite coordinates), so no thread throws.
  for (int64_t b = 0; b < B; ++b) {
    const float* p = xyz + b * N * 3;
    for (int64_t i = 0; i < 3 * N; ++i)
      if (!std::isfinite(p[i]))
        throw ArgError("xyz contains NaN or inf (batch " + std::to_string(b) + ", point " + std::to_string(i / 3) + ")");
  }
  // Splitting one cloud pays off only when there is enough work per step.
  const bool split_cloud = num_threads >= 2 && N >= 4096 && npoint >= 64 && B < num_threads;
  if (split_cloud) {
    for (int64_t b = 0; b < B; ++b) fps_two_threads(xyz + b * N * 3, N, npoint, out + b * npoint);
    return;
  }
  parallel_for(B, num_threads, 1, [&](int64_t b0, int64_t b1) {
    for (int64_t b = b0; b < b1; ++b) fps_serial(xyz + b * N * 3, N, npoint, out + b * npoint);
  });
}

}  // namespace regnet
