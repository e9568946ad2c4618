#pragma once
// Scenes made in code: the thesis's test scenes at its sizes and the hard cases of
// shared/scenes/README.md. Generated meshes are deterministic (no random state), so a file
// generated on one machine equals the one generated on another, bit for bit.

#include <cstdint>
#include <filesystem>

#include "absl/status/statusor.h"
#include "scene/mesh.h"
#include "scene/ply.h"

namespace shardcast::scene {

// A UV sphere: `slices` around +Y, `stacks` from pole to pole, one vertex at each pole,
// 2 * slices * (stacks - 1) triangles, outward winding, per-vertex unit normals when asked.
// 1152 x 577 gives shared/scenes' sphere_1m (1,327,104 triangles, 663,554 vertices).
Mesh make_uv_sphere(std::uint32_t slices, std::uint32_t stacks, double radius, bool normals);
// The UV sphere whose triangle count is nearest to `triangles` (slices = 2 * (stacks - 1)).
Mesh make_sphere(std::uint64_t triangles, bool normals);

// A lattice of `nodes`^3 nodes at unit spacing, one closed 12-triangle box per beam segment
// (x beams, then y, then z); x/y/z beams have half-widths 0.03/0.025/0.02, so crossing beams
// never share a plane. 26 nodes give shared/scenes' lattice (608,400 triangles).
Mesh make_lattice(std::uint32_t nodes);

// 1-to-4 midpoint subdivision: midpoints computed in double and shared per edge (watertight
// where the input is); child k of parent t has id 4t + k, the children being (a, ab, ca),
// (ab, b, bc), (ca, bc, c), (ab, bc, ca). Normals and colors are interpolated at midpoints.
// Fails when the result would exceed 2^32 - 1 triangles.
absl::StatusOr<Mesh> subdivide(const Mesh& mesh, int levels);

// A height-field "manuscript": a page of engraved glyph rows, cells x cells quads of two
// triangles each. 1468 gives ~4.31M triangles, the thesis's manuscript size. It stands in for
// the scanned manuscript the thesis used (not available here): a near-flat, very dense surface,
// which is what loads a BSP and a grid the way the scan did. The page lies in the xz plane, so
// the standard orbit (about +Y) sees it edge-on, its rays grazing along it; views from above
// (docs/scale/manuscript_above.cams) see it face-on.
Mesh make_manuscript(std::uint32_t cells);
// The same scene written to `path` as write_ply(make_manuscript(cells), options) writes it, byte for
// byte, streaming: a 100M-triangle page (cells 7072) holds the writer's buffer, not the mesh.
// Returns the file's counts.
absl::StatusOr<PlyLayout> write_manuscript(std::uint32_t cells, const std::filesystem::path& path,
                                           const PlyWriteOptions& options = {});

// A "turbine": a cylindrical hub along +Z (the orbit sees it face-on at view 0) with 24 twisted, cambered blades, each a closed thin
// shell (upper and lower skin, leading and trailing edges, root and tip caps) of about
// `triangles` / 25 triangles, the hub the rest. It stands in for the scanned turbine blade of
// the thesis (not available here): thin, curved parts close together, where rays graze one
// blade and pass to the next, and where a BSP cut splits many blades.
Mesh make_turbine(std::uint64_t triangles);

// The decimated Stanford bunny of shared/scenes/bunny.ply (3,674 triangles), compiled into
// the library: the default scene, here without any file.
absl::StatusOr<Mesh> embedded_bunny();

// The hard cases of shared/scenes/README.md.
Mesh make_cube();                       // hard/cube.ply
Mesh make_degenerate();                 // hard/degenerate.ply
Mesh make_flat_grid();                  // hard/grid_flat.ply
Mesh make_tilted_grid();                // hard/grid_tilted.ply (rounded to float)
Mesh offset_mesh(const Mesh& mesh, const glm::dvec3& offset);  // hard/bunny_far*.ply
Mesh make_stadium(const Mesh& bunny);   // hard/stadium.ply
Mesh make_duplicates(const Mesh& bunny);  // hard/bunny_dups.ply

// Rounds every position to float, as writing and reading back a float PLY does.
void round_positions_to_float(Mesh& mesh);

}  // namespace shardcast::scene
