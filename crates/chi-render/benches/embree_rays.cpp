// Embree 3 reference for chi's renderer benchmark: traces the rays that `chi_render::bench`
// dumped (`BenchConfig::dump_rays`) against the same triangles with single-ray rtcIntersect1
// (closest hit) or rtcOccluded1 (shadow rays) and prints the throughput, so chi's throughput can
// be compared on identical work.
//
// Build (Debian bookworm: `apt-get install -y libembree-dev g++`):
//   g++ -O3 -march=native -std=c++17 -pthread -o embree_rays crates/chi-render/benches/embree_rays.cpp -lembree3
// Run:
//   embree_rays RAYS.bin THREADS REPETITIONS
// `chi_render::bench` runs it itself, interleaved with its own measurements, when
// `BenchConfig::embree` names the built program.
//
// The environment variable EMBREE_CONFIG, when set, is passed to rtcNewDevice (e.g.
// "max_isa=sse2" to restrict Embree to the SSE2 code chi's default build uses, or "verbose=1").
//
// Input (little-endian), as written by chi_render::bench:
//   8 bytes   magic "CHIRAYS1" (closest-hit rays) or "CHIOCCL1" (occlusion rays)
//   u64       triangle count T
//   u64       ray count R
//   T x 9 f32 triangle vertices v0.xyz v1.xyz v2.xyz (world, metres)
//   R x 8 f32 rays: origin.xyz, unit direction.xyz, t_min, t_max
//   R x f32   chi's closest-hit distance along the ray (+inf for a miss); for occlusion rays
//             0 where chi found the ray blocked, +inf where it is free
//
// Output, one line each:
//   embree VERSION
//   build seconds=S                       (rtcCommitScene, all threads)
//   agreement fraction=F rays=R           (same hit/miss as chi and |t - t_chi| <= 1e-4 max(1, t))
//   trace threads=N seconds=S rays=R hits=H   (once per repetition, after one untimed warm-up pass)
// Exit status 1 with a message on stderr for unreadable or malformed input.

#include <embree3/rtcore.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <limits>
#include <thread>
#include <vector>

namespace {

constexpr size_t kChunk = 1024;  // rays per work item, as in chi_render::bench

[[noreturn]] void fail(const char* what) {
  std::fprintf(stderr, "embree_rays: %s\n", what);
  std::exit(1);
}

template <typename T>
void read_exact(std::ifstream& in, T* data, size_t count) {
  in.read(reinterpret_cast<char*>(data), static_cast<std::streamsize>(count * sizeof(T)));
  if (!in) fail("input file is truncated");
}

// Traces rays [0, n) in chunks claimed from a shared counter; returns the hit count and, when
// `t_hit` is non-null, stores each ray's hit distance (+inf for a miss). With `occluded`, asks
// rtcOccluded1 instead and stores 0 for a blocked ray.
size_t trace(RTCScene scene, const std::vector<float>& rays, size_t n, unsigned threads, bool occluded,
             float* t_hit) {
  std::atomic<size_t> next{0};
  std::atomic<size_t> hits{0};
  auto work = [&]() {
    RTCIntersectContext context;
    rtcInitIntersectContext(&context);
    size_t local_hits = 0;
    for (size_t start; (start = next.fetch_add(kChunk)) < n;) {
      size_t end = start + kChunk < n ? start + kChunk : n;
      for (size_t i = start; i < end; ++i) {
        const float* r = &rays[8 * i];
        RTCRayHit rh;
        rh.ray.org_x = r[0];
        rh.ray.org_y = r[1];
        rh.ray.org_z = r[2];
        rh.ray.dir_x = r[3];
        rh.ray.dir_y = r[4];
        rh.ray.dir_z = r[5];
        rh.ray.tnear = r[6];
        rh.ray.tfar = r[7];
        rh.ray.time = 0.0f;
        rh.ray.mask = 0xFFFFFFFFu;
        rh.ray.id = 0;
        rh.ray.flags = 0;
        rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
        rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
        bool hit;
        if (occluded) {
          rtcOccluded1(scene, &context, &rh.ray);
          hit = rh.ray.tfar == -std::numeric_limits<float>::infinity();
          if (hit) rh.ray.tfar = 0.0f;
        } else {
          rtcIntersect1(scene, &context, &rh);
          hit = rh.hit.geomID != RTC_INVALID_GEOMETRY_ID;
        }
        local_hits += hit;
        if (t_hit) t_hit[i] = hit ? rh.ray.tfar : std::numeric_limits<float>::infinity();
      }
    }
    hits += local_hits;
  };
  std::vector<std::thread> pool;
  for (unsigned k = 1; k < threads; ++k) pool.emplace_back(work);
  work();
  for (auto& t : pool) t.join();
  return hits;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 4) fail("usage: embree_rays RAYS.bin THREADS REPETITIONS");
  const long threads = std::strtol(argv[2], nullptr, 10);
  const long reps = std::strtol(argv[3], nullptr, 10);
  if (threads < 1 || reps < 1) fail("THREADS and REPETITIONS must be positive integers");

  std::ifstream in(argv[1], std::ios::binary);
  if (!in) fail("cannot open the input file");
  char magic[8];
  read_exact(in, magic, 8);
  const bool occluded = std::memcmp(magic, "CHIOCCL1", 8) == 0;
  if (!occluded && std::memcmp(magic, "CHIRAYS1", 8) != 0) fail("not a chi ray dump (bad magic)");
  uint64_t tris = 0, n = 0;
  read_exact(in, &tris, 1);
  read_exact(in, &n, 1);
  if (tris == 0 || tris > (1ull << 31) || n > (1ull << 31)) fail("implausible triangle or ray count");
  std::vector<float> vertices(9 * tris);
  read_exact(in, vertices.data(), vertices.size());
  std::vector<float> rays(8 * n);
  read_exact(in, rays.data(), rays.size());
  std::vector<float> chi_t(n);
  read_exact(in, chi_t.data(), chi_t.size());

  RTCDevice device = rtcNewDevice(std::getenv("EMBREE_CONFIG"));
  if (!device) fail("rtcNewDevice failed");
  std::printf("embree %zd.%zd.%zd\n", rtcGetDeviceProperty(device, RTC_DEVICE_PROPERTY_VERSION_MAJOR),
              rtcGetDeviceProperty(device, RTC_DEVICE_PROPERTY_VERSION_MINOR),
              rtcGetDeviceProperty(device, RTC_DEVICE_PROPERTY_VERSION_PATCH));

  auto build_start = std::chrono::steady_clock::now();
  RTCScene scene = rtcNewScene(device);
  RTCGeometry geom = rtcNewGeometry(device, RTC_GEOMETRY_TYPE_TRIANGLE);
  float* vb = static_cast<float*>(
      rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float), 3 * tris));
  unsigned* ib = static_cast<unsigned*>(
      rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned), tris));
  if (!vb || !ib) fail("rtcSetNewGeometryBuffer failed");
  std::memcpy(vb, vertices.data(), vertices.size() * sizeof(float));
  for (uint64_t i = 0; i < 3 * tris; ++i) ib[i] = static_cast<unsigned>(i);
  rtcCommitGeometry(geom);
  rtcAttachGeometry(scene, geom);
  rtcReleaseGeometry(geom);
  rtcCommitScene(scene);
  std::chrono::duration<double> build = std::chrono::steady_clock::now() - build_start;
  std::printf("build seconds=%.6f\n", build.count());

  // Warm-up pass on all requested threads, also checked against chi's hits.
  std::vector<float> t_hit(n);
  trace(scene, rays, n, static_cast<unsigned>(threads), occluded, t_hit.data());
  size_t agree = 0;
  for (size_t i = 0; i < n; ++i) {
    bool eh = std::isfinite(t_hit[i]), ch = std::isfinite(chi_t[i]);
    if (eh != ch) continue;
    if (!eh || std::fabs(t_hit[i] - chi_t[i]) <= 1e-4f * std::fmax(1.0f, t_hit[i])) ++agree;
  }
  std::printf("agreement fraction=%.6f rays=%llu\n", n ? double(agree) / double(n) : 1.0,
              static_cast<unsigned long long>(n));

  for (long k = 0; k < reps; ++k) {
    auto start = std::chrono::steady_clock::now();
    size_t hits = trace(scene, rays, n, static_cast<unsigned>(threads), occluded, nullptr);
    std::chrono::duration<double> s = std::chrono::steady_clock::now() - start;
    std::printf("trace threads=%ld seconds=%.6f rays=%llu hits=%zu\n", threads, s.count(),
                static_cast<unsigned long long>(n), hits);
  }
  std::fflush(stdout);
  rtcReleaseScene(scene);
  rtcReleaseDevice(device);
  return 0;
}
