// CGAL Mesh_3 on a multi-label implicit domain (src/ffi/cgal_mesh3.rs), in a child.
#include "cpp/cgal_mesh3.h"

#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Labeled_mesh_domain_3.h>
#include <CGAL/Mesh_complex_3_in_triangulation_3.h>
#include <CGAL/Mesh_criteria_3.h>
#include <CGAL/Mesh_triangulation_3.h>
#include <CGAL/Random.h>
#include <CGAL/exude_mesh_3.h>
#include <CGAL/odt_optimize_mesh_3.h>
#include <CGAL/perturb_mesh_3.h>
#include <CGAL/refine_mesh_3.h>

#include <chrono>

#include <signal.h>

#include <cmath>
#include <exception>
#include <sstream>
#include <string>
#include <unordered_map>
#include <vector>

#include "chdmesh/src/ffi/cgal_mesh3.rs.h"
#include "cpp/forked.h"

namespace chdmesh {
namespace mesh3 {
namespace {

using K = CGAL::Exact_predicates_inexact_constructions_kernel;
using Domain = CGAL::Labeled_mesh_domain_3<K>;
using Tr = CGAL::Mesh_triangulation_3<Domain, CGAL::Default,
                                      CGAL::Sequential_tag>::type;
using C3t3 = CGAL::Mesh_complex_3_in_triangulation_3<Tr>;
using Criteria = CGAL::Mesh_criteria_3<Tr>;
using Point = K::Point_3;

// The labelling function: voxel (i, j, k) has its centre at
// (i*sx, j*sy, k*sz); the label at p is the channel with the largest
// trilinear interpolation (ties: the first channel), background outside
// the grid's box of centres.
struct Field {
  int nx, ny, nz, nk;
  double sx, sy, sz;
  const uint8_t* data;
  std::vector<int> labels;

  int operator()(const Point& p) const {
    const double x = p.x() / sx, y = p.y() / sy, z = p.z() / sz;
    if (!(x >= 0 && y >= 0 && z >= 0 && x <= nx - 1 && y <= ny - 1 &&
          z <= nz - 1))
      return 0;
    const int i = std::min(int(x), nx - 2), j = std::min(int(y), ny - 2),
              k = std::min(int(z), nz - 2);
    const double fx = x - i, fy = y - j, fz = z - k;
    double w[8];
    std::size_t at[8];
    for (int c = 0; c < 8; ++c) {
      const int di = c & 1, dj = (c >> 1) & 1, dk = (c >> 2) & 1;
      w[c] = (di ? fx : 1 - fx) * (dj ? fy : 1 - fy) * (dk ? fz : 1 - fz);
      at[c] = (std::size_t(i + di) +
               std::size_t(nx) * (std::size_t(j + dj) +
                                  std::size_t(ny) * std::size_t(k + dk))) *
              std::size_t(nk);
    }
    int best = 0;
    double best_v = -1;
    for (int ch = 0; ch < nk; ++ch) {
      double v = 0;
      for (int c = 0; c < 8; ++c) v += w[c] * data[at[c] + ch];
      if (v > best_v) {
        best_v = v;
        best = ch;
      }
    }
    return labels[best];
  }
};

// Inserts the surface points found on the seed segments (pairs of points
// with different labels), as CGAL's initialize_triangulation_from_labeled_image
// does, so that no small component is missed by random-ray initialisation.
void insert_seeds(C3t3& c3t3, const Domain& domain,
                  rust::Slice<const double> seeds) {
  Tr& tr = c3t3.triangulation();
  auto intersect = domain.construct_intersection_object();
  for (std::size_t s = 0; s + 6 <= seeds.size(); s += 6) {
    const Point a(seeds[s], seeds[s + 1], seeds[s + 2]);
    const Point b(seeds[s + 3], seeds[s + 4], seeds[s + 5]);
    const auto hit = intersect(K::Segment_3(a, b));
    if (std::get<2>(hit) == 0) continue;
    auto v = tr.insert(Tr::Point(std::get<0>(hit)));
    if (v == Tr::Vertex_handle()) continue;
    c3t3.set_dimension(v, 2);
    c3t3.set_index(v, std::get<1>(hit));
  }
  if (tr.dimension() != 3)
    throw std::runtime_error(
        "the seed points span no volume (a structure thinner than the grid)");
}

// The cells of the complex (positively oriented, with their labels) over
// the vertices they use, numbered in order of first use. The facets are
// not sent: the Rust side derives them from the cells.
struct Packed {
  std::vector<double> xyz;
  std::vector<uint32_t> tets;
  std::vector<uint8_t> cell_labels;
};

uint32_t number(std::unordered_map<Tr::Vertex_handle, uint32_t>& ids,
                std::vector<double>& xyz, const Tr& tr, Tr::Vertex_handle v) {
  auto it = ids.find(v);
  if (it != ids.end()) return it->second;
  const uint32_t id = uint32_t(ids.size());
  ids.emplace(v, id);
  const auto p = tr.point(v);
  xyz.push_back(p.x());
  xyz.push_back(p.y());
  xyz.push_back(p.z());
  return id;
}

Packed pack(const C3t3& c3t3) {
  Packed out;
  const Tr& tr = c3t3.triangulation();
  std::unordered_map<Tr::Vertex_handle, uint32_t> ids;
  for (auto c = c3t3.cells_in_complex_begin(); c != c3t3.cells_in_complex_end();
       ++c) {
    Tr::Vertex_handle v[4];
    for (int t = 0; t < 4; ++t) v[t] = c->vertex(t);
    if (CGAL::orientation(tr.point(v[0]).point(), tr.point(v[1]).point(),
                          tr.point(v[2]).point(), tr.point(v[3]).point()) ==
        CGAL::NEGATIVE)
      std::swap(v[2], v[3]);
    for (int t = 0; t < 4; ++t)
      out.tets.push_back(number(ids, out.xyz, tr, v[t]));
    out.cell_labels.push_back(uint8_t(c3t3.subdomain_index(c)));
  }
  return out;
}

Criteria make_criteria(const Mesh3Criteria& c) {
  namespace params = CGAL::parameters;
  return Criteria(params::facet_angle = c.facet_angle,
                  params::facet_size = c.facet_size,
                  params::facet_distance = c.facet_distance,
                  params::cell_radius_edge_ratio = c.cell_radius_edge_ratio,
                  params::cell_size = c.cell_size);
}

// The child's work: the payload is status (0 ok, -1 exception), the
// message, then the packed arrays.
std::string mesh_in_child(const Field& field, rust::Slice<const double> seeds,
                          const Mesh3Criteria& c) {
  std::string buf;
  try {
    CGAL::get_default_random() = CGAL::Random(c.seed);
    CGAL::Random rng(c.seed);
    const CGAL::Bbox_3 box(-field.sx, -field.sy, -field.sz, field.nx * field.sx,
                           field.ny * field.sy, field.nz * field.sz);
    Domain domain(std::function<int(const Point&)>(field), box, c.relative_error, CGAL::Null_subdomain_index(), &rng);
    const Criteria criteria = make_criteria(c);
    C3t3 c3t3;
    insert_seeds(c3t3, domain, seeds);
    namespace params = CGAL::parameters;
    std::ostringstream log;
    auto t0 = std::chrono::steady_clock::now();
    auto lap = [&](const char* what) {
      const auto t1 = std::chrono::steady_clock::now();
      log << what << " " << std::chrono::duration<double>(t1 - t0).count()
          << " s, " << c3t3.triangulation().number_of_vertices()
          << " vertices, " << c3t3.number_of_cells_in_complex() << " cells; ";
      t0 = t1;
    };
    lap("seeds");
    CGAL::refine_mesh_3(
        c3t3, domain, criteria, params::no_odt(), params::no_lloyd(),
        params::no_perturb(), params::no_exude(),
        params::mesh_3_options(params::maximal_number_of_vertices =
                                   std::size_t(c.max_vertices)));
    lap("refine");
    if (c.odt_iterations > 0) {
      CGAL::odt_optimize_mesh_3(c3t3, domain, params::time_limit = 0,
                                params::max_iteration_number = int(c.odt_iterations));
      lap("odt");
    }
    if (c.perturb_bound > 0) {
      CGAL::perturb_mesh_3(c3t3, domain, params::time_limit = 0,
                           params::sliver_bound = c.perturb_bound);
      lap("perturb");
    }
    if (c.exude_bound > 0) {
      CGAL::exude_mesh_3(c3t3, params::time_limit = 0,
                         params::sliver_bound = c.exude_bound);
      lap("exude");
    }
    c3t3.remove_isolated_vertices();
    if (c.max_vertices > 0 &&
        c3t3.triangulation().number_of_vertices() >= c.max_vertices)
      throw std::runtime_error("reached the vertex cap");
    Packed p = pack(c3t3);
    forked::put_scalar(buf, int32_t(0));
    const std::string l = log.str();
    forked::put_array(buf, l.data(), l.size());
    forked::put_array(buf, p.xyz.data(), p.xyz.size());
    forked::put_array(buf, p.tets.data(), p.tets.size());
    forked::put_array(buf, p.cell_labels.data(), p.cell_labels.size());
  } catch (const std::exception& e) {
    buf.clear();
    forked::put_scalar(buf, int32_t(-1));
    const std::string m = e.what();
    forked::put_array(buf, m.data(), m.size());
  } catch (...) {
    buf.clear();
    forked::put_scalar(buf, int32_t(-1));
    const std::string m = "unknown exception";
    forked::put_array(buf, m.data(), m.size());
  }
  return buf;
}

// Turns what came back from the child into the output (or its error).
void unpack(const forked::ForkResult& r, unsigned limit, Mesh3Output& out) {
  if (!r.error.empty()) {
    out.error = "mesh_3: " + r.error;
    return;
  }
  if (WIFSIGNALED(r.wstatus)) {
    const int sig = WTERMSIG(r.wstatus);
    std::ostringstream os;
    if (sig == SIGALRM)
      os << "mesh_3 ran past its time limit of " << limit << " s";
    else
      os << "mesh_3 crashed (signal " << sig << ", " << strsignal(sig) << ")";
    out.error = os.str();
    return;
  }
  forked::Reader rd{r.payload.data(), r.payload.data() + r.payload.size()};
  int32_t status = 1;
  std::vector<char> message;
  rd.scalar(status);
  rd.array<char>(message);
  if (!r.framed || !rd.ok) {
    out.error = "mesh_3: the child exited without a complete result";
    return;
  }
  if (status != 0) {
    out.error = "mesh_3 failed: " + std::string(message.begin(), message.end());
    return;
  }
  out.log = std::string(message.begin(), message.end());
  rd.array<double>(out.xyz);
  rd.array<uint32_t>(out.tets);
  rd.array<uint8_t>(out.cell_labels);
  if (!rd.ok) out.error = "mesh_3: the child's result is truncated";
}

}  // namespace

Mesh3Output mesh_labeled_field(const Mesh3Field& f,
                               rust::Slice<const uint8_t> channels,
                               rust::Slice<const uint8_t> labels,
                               rust::Slice<const double> seeds,
                               const Mesh3Criteria& criteria) {
  Mesh3Output out;
  const std::size_t n = std::size_t(f.nx) * f.ny * f.nz * labels.size();
  if (f.nx < 2 || f.ny < 2 || f.nz < 2 || labels.empty() ||
      channels.size() != n) {
    out.error = "mesh_3: the field's arrays do not match its grid";
    return out;
  }
  Field field{int(f.nx), int(f.ny), int(f.nz), int(labels.size()),
              f.sx, f.sy, f.sz, channels.data(),
              std::vector<int>(labels.begin(), labels.end())};
  const unsigned limit = unsigned(std::ceil(criteria.time_limit_s));
  const auto r = forked::run_forked(
      [&] { return mesh_in_child(field, seeds, criteria); }, limit);
  unpack(r, limit, out);
  return out;
}

}  // namespace mesh3
}  // namespace chdmesh
