// The scene as the kernels read it (gpu/gpu_scene.h uploads it). Optional attributes are
// compiled in only where the scene has them: SC_HAS_NORMALS, SC_HAS_COLORS.

layout(binding = SC_IMAGE_POSITIONS, rgba32f) readonly uniform imageBuffer positions;
layout(binding = SC_IMAGE_CELL_TRIANGLES, rgba32ui) readonly uniform uimageBuffer cell_triangles;
#ifdef SC_HAS_NORMALS
layout(std430, binding = SC_SSBO_NORMALS) readonly buffer Normals { float normals[]; };
#endif
#ifdef SC_HAS_COLORS
layout(std430, binding = SC_SSBO_COLORS) readonly buffer Colors { uint colors[]; };
#endif
// The offsets are read twice a cell and the corners once a triangle, where a buffer texture
// beats llvmpipe's bounds-checked SSBO gather (the 0.94M-triangle bunny's 1024^2 frame:
// offsets 7 %, corners 13 % faster as textures). The planes and maps are not: as textures the
// maps changed nothing and the planes were 25 % slower; as images the maps changed nothing.
layout(binding = SC_IMAGE_CELL_OFFSETS, r32ui) readonly uniform uimageBuffer cell_offsets;
layout(binding = SC_IMAGE_CELL_SPLITS, r32ui) readonly uniform uimageBuffer cell_splits;
layout(std430, binding = SC_SSBO_PLANES) readonly buffer Planes { float planes[]; };
// The cluster's cells, lo then hi (ray passing asks where a ray left the previous one).
layout(std430, binding = SC_SSBO_CELLS) readonly buffer Cells { dvec4 cells[]; };
#if SC_TRAVERSAL != SC_TRAVERSAL_DDA
layout(std430, binding = SC_SSBO_EMPTY_SPACE) readonly buffer EmptySpace { uint empty_space[]; };
#endif

// GLSL promises no infinities from arithmetic; the bit pattern is exact.
float infinity() { return uintBitsToFloat(0x7F800000u); }

vec3 vertex_position(uint v) {
  return imageLoad(positions, int(v)).xyz;
}

// Entry r of the grid's lists: its triangle's corners, lexicographically ordered by position
// (see intersect.glsl), and its global id.
uvec4 triangle_texel(uint r) { return imageLoad(cell_triangles, int(r)); }
uvec3 triangle_corners(uint r) { return triangle_texel(r).xyz; }
uint triangle_id(uint r) { return triangle_texel(r).w; }

// Cell c's triangles are entries cell_offset(c) .. cell_offset(c + 1) - 1.
uint cell_offset(uint c) { return imageLoad(cell_offsets, int(c)).x; }

// How cell c's list is split (SC_SPLIT_* in layout.h).
uint cell_split(uint c) { return imageLoad(cell_splits, int(c)).x; }

// Byte i of the empty-space map (scene/empty_space.h's layouts are byte arrays).
#if SC_TRAVERSAL != SC_TRAVERSAL_DDA
uint empty_space_byte(uint i) { return (empty_space[i >> 2u] >> ((i & 3u) * 8u)) & 0xFFu; }
#endif
