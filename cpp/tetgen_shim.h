// C++ side of the TetGen bridge (src/ffi/tetgen.rs). TetGen 1.5.0 runs in a
// fork()ed child so that its crashes (the error path double-frees) become
// ordinary errors in the parent; see the module docs in src/ffi/tetgen.rs.
#pragma once

#include <cstdint>

#include "rust/cxx.h"

namespace chdmesh {

struct TetgenOutput;

// Runs tetrahedralize(switches) on the surface (points: 3 per vertex,
// triangles: 3 per face, 0-based, each triangle its own facet with marker
// i + 1) in a child process. Never throws: failures are in `error`.
TetgenOutput run_tetgen(rust::Slice<const double> points,
                        rust::Slice<const int32_t> triangles,
                        rust::Str switches);

}  // namespace chdmesh
