// Self-intersection and pairwise intersection tests, and the
// closed/manifold check (src/ffi/cgal.rs).
#define CHDMESH_CGAL_IMPL
#include "cpp/cgal_common.h"

#include <CGAL/Bbox_3.h>
#include <CGAL/Polygon_mesh_processing/self_intersections.h>
#include <CGAL/box_intersection_d.h>

#include <algorithm>
#include <utility>

namespace PMP = CGAL::Polygon_mesh_processing;

namespace chdmesh {
namespace cgal {

using namespace cgal_impl;

// Sorts and de-duplicates face pairs and flattens them for the bridge.
static rust::Vec<uint32_t> sorted_flat_pairs(std::vector<std::pair<uint32_t, uint32_t>>& p) {
  std::sort(p.begin(), p.end());
  p.erase(std::unique(p.begin(), p.end()), p.end());
  rust::Vec<uint32_t> out;
  out.reserve(2 * p.size());
  for (const auto& q : p) {
    out.push_back(q.first);
    out.push_back(q.second);
  }
  return out;
}

rust::Vec<uint32_t> self_intersections(rust::Slice<const double> xyz,
                                       rust::Slice<const uint32_t> tri) {
  Mesh m = build_mesh(xyz, tri);
  std::vector<std::pair<face_descriptor, face_descriptor>> pairs;
  PMP::self_intersections(faces(m), m, std::back_inserter(pairs));
  std::vector<std::pair<uint32_t, uint32_t>> p;
  p.reserve(pairs.size());
  for (const auto& fp : pairs) {
    uint32_t a = uint32_t(fp.first), b = uint32_t(fp.second);
    p.emplace_back(std::min(a, b), std::max(a, b));
  }
  return sorted_flat_pairs(p);
}

bool does_self_intersect(rust::Slice<const double> xyz,
                         rust::Slice<const uint32_t> tri) {
  Mesh m = build_mesh(xyz, tri);
  return PMP::does_self_intersect(m);
}

namespace {

using Box = CGAL::Box_intersection_d::Box_with_info_d<double, 3, uint32_t>;

std::vector<K::Triangle_3> triangles(rust::Slice<const double> xyz,
                                     rust::Slice<const uint32_t> tri) {
  check_arrays(xyz, tri);
  std::vector<K::Triangle_3> t(tri.size() / 3);
  auto p = [&](uint32_t i) {
    return Point(xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]);
  };
  for (std::size_t f = 0; f < t.size(); ++f) {
    t[f] = K::Triangle_3(p(tri[3 * f]), p(tri[3 * f + 1]), p(tri[3 * f + 2]));
    if (t[f].is_degenerate())
      throw std::invalid_argument("degenerate (zero-area) triangle " +
                                  std::to_string(f));
  }
  return t;
}

std::vector<Box> boxes(const std::vector<K::Triangle_3>& t) {
  std::vector<Box> b;
  b.reserve(t.size());
  for (std::size_t f = 0; f < t.size(); ++f)
    b.emplace_back(t[f].bbox(), uint32_t(f));
  return b;
}

}  // namespace

rust::Vec<uint32_t> intersecting_pairs_between(
    rust::Slice<const double> a_xyz, rust::Slice<const uint32_t> a_tri,
    rust::Slice<const double> b_xyz, rust::Slice<const uint32_t> b_tri) {
  const std::vector<K::Triangle_3> ta = triangles(a_xyz, a_tri);
  const std::vector<K::Triangle_3> tb = triangles(b_xyz, b_tri);
  std::vector<Box> ba = boxes(ta), bb = boxes(tb);
  std::vector<std::pair<uint32_t, uint32_t>> p;
  K::Do_intersect_3 do_intersect = K().do_intersect_3_object();
  CGAL::box_intersection_d(
      ba.begin(), ba.end(), bb.begin(), bb.end(),
      [&](const Box& x, const Box& y) {
        if (do_intersect(ta[x.info()], tb[y.info()]))
          p.emplace_back(x.info(), y.info());
      });
  return sorted_flat_pairs(p);
}

namespace {

// Whether two faces of a complex that share `shared` vertex indices meet
// anywhere else than in what they share (see complex_intersections).
bool faces_cross(const std::array<uint32_t, 3>& a, const std::array<uint32_t, 3>& b,
                 const std::vector<Point>& p) {
  int shared = 0, sa[3] = {-1, -1, -1};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      if (a[i] == b[j]) {
        sa[i] = j;
        ++shared;
      }
  const K::Triangle_3 ta(p[a[0]], p[a[1]], p[a[2]]);
  const K::Triangle_3 tb(p[b[0]], p[b[1]], p[b[2]]);
  if (shared == 0) return CGAL::do_intersect(ta, tb);
  if (shared == 3) return true;  // the same triangle twice
  if (shared == 2) {
    // Edge (u, v) shared; they overlap beyond it only when coplanar with
    // the opposite vertices on the same side of the edge.
    int ra = 0, rb = 0;
    while (sa[ra] >= 0) ++ra;
    while (b[rb] == a[(ra + 1) % 3] || b[rb] == a[(ra + 2) % 3]) ++rb;
    const Point &u = p[a[(ra + 1) % 3]], &v = p[a[(ra + 2) % 3]];
    return CGAL::orientation(u, v, p[a[ra]], p[b[rb]]) == CGAL::COPLANAR &&
           CGAL::coplanar_orientation(u, v, p[a[ra]], p[b[rb]]) == CGAL::POSITIVE;
  }
  // One vertex shared: they meet elsewhere iff the edge of either opposite
  // the shared vertex meets the other triangle.
  int ia = 0, ib = 0;
  while (sa[ia] < 0) ++ia;
  ib = sa[ia];
  const K::Segment_3 ea(p[a[(ia + 1) % 3]], p[a[(ia + 2) % 3]]);
  const K::Segment_3 eb(p[b[(ib + 1) % 3]], p[b[(ib + 2) % 3]]);
  return CGAL::do_intersect(ea, tb) || CGAL::do_intersect(eb, ta);
}

}  // namespace

rust::Vec<uint32_t> complex_intersections(rust::Slice<const double> xyz,
                                          rust::Slice<const uint32_t> tri) {
  check_arrays(xyz, tri);
  std::vector<Point> p(xyz.size() / 3);
  for (std::size_t i = 0; i < p.size(); ++i)
    p[i] = Point(xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]);
  const std::size_t n = tri.size() / 3;
  std::vector<std::array<uint32_t, 3>> f(n);
  std::vector<std::pair<uint32_t, uint32_t>> out;
  std::vector<Box> b;
  b.reserve(n);
  for (std::size_t i = 0; i < n; ++i) {
    f[i] = {tri[3 * i], tri[3 * i + 1], tri[3 * i + 2]};
    if (CGAL::collinear(p[f[i][0]], p[f[i][1]], p[f[i][2]]))
      out.emplace_back(uint32_t(i), uint32_t(i));
    else
      b.emplace_back(p[f[i][0]].bbox() + p[f[i][1]].bbox() + p[f[i][2]].bbox(),
                     uint32_t(i));
  }
  CGAL::box_self_intersection_d(b.begin(), b.end(), [&](const Box& x, const Box& y) {
    if (faces_cross(f[x.info()], f[y.info()], p))
      out.emplace_back(std::min(x.info(), y.info()), std::max(x.info(), y.info()));
  });
  return sorted_flat_pairs(out);
}

uint8_t closed_manifold_bits(rust::Slice<const uint32_t> tri) {
  if (tri.size() % 3 != 0)
    throw std::invalid_argument("flat triangle array not a multiple of 3");
  std::vector<std::array<std::size_t, 3>> polys(tri.size() / 3);
  std::vector<std::pair<uint32_t, uint32_t>> edges;
  edges.reserve(tri.size());
  for (std::size_t f = 0; f < polys.size(); ++f) {
    polys[f] = {tri[3 * f], tri[3 * f + 1], tri[3 * f + 2]};
    for (int e = 0; e < 3; ++e) {
      uint32_t a = tri[3 * f + e], b = tri[3 * f + (e + 1) % 3];
      edges.emplace_back(std::min(a, b), std::max(a, b));
    }
  }
  std::sort(edges.begin(), edges.end());
  bool closed = true;
  for (std::size_t i = 0; i < edges.size();) {
    std::size_t j = i + 1;
    while (j < edges.size() && edges[j] == edges[i]) ++j;
    if (j - i == 1) closed = false;
    i = j;
  }
  const bool manifold =
      !polys.empty() && PMP::is_polygon_soup_a_polygon_mesh(polys);
  return uint8_t((closed ? 1 : 0) | (manifold ? 2 : 0));
}

}  // namespace cgal
}  // namespace chdmesh
