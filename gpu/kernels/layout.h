// The layout that the host (gpu/*.cpp) and the GLSL kernels (gpu/kernels/*.glsl) share: binding
// points, traversal codes and the per-frame uniform block. C++ includes this file; the kernels
// get it prepended, so the two can never disagree about an offset (the static_asserts below pin
// the std140 offsets the GLSL compiler will use).
//
// Buffers are SSBOs (std430) of 32-bit scalars, never vec3 arrays (std430 pads a vec3 array
// to 16 bytes per element). The arrays the triangle loop reads are the exception: buffer
// textures of four-component texels read with imageLoad, because llvmpipe turns each scalar
// SSBO read into a loop over the lanes, and a texel fetch of any format but RGBA8 into a call
// (every live vector register spilled around it), while it inlines an image load. One 16-byte
// load reads a vertex, or a triangle's corners and id (measured on the 0.94M-triangle bunny's
// 1024^2 frame: positions as RGB32F textures 530 -> 403 ms, RGBA 14 % faster again; as images
// 5-7 % faster again; see gpu/kernels/scene_data.glsl for the arrays that stayed SSBOs).
#ifdef __cplusplus
#pragma once
#include <cstddef>
#include <cstdint>

#include <glm/vec4.hpp>

namespace shardcast::gpu::layout {
using dvec4 = glm::dvec4;
using vec4 = glm::vec4;
using ivec4 = glm::ivec4;
#define SC_UNIFORM_BLOCK_BEGIN(name, binding_point) struct name {
#define SC_UNIFORM_BLOCK_END(name, instance) };
#else
#define SC_UNIFORM_BLOCK_BEGIN(name, binding_point) \
  layout(std140, binding = binding_point) uniform name {
#define SC_UNIFORM_BLOCK_END(name, instance) } instance;
#endif

// Traversal codes, the values of scene::Traversal (checked in gpu/renderer.cpp).
#define SC_TRAVERSAL_DDA 0
#define SC_TRAVERSAL_PROXIMITY_CLOUDS 1
#define SC_TRAVERSAL_ANISOTROPIC_CHESSBOARD 2
#define SC_TRAVERSAL_EXTENDED_ANISOTROPIC_CHESSBOARD 3
#define SC_TRAVERSAL_BVH 4

// Uniform block binding.
#define SC_UBO_FRAME 0

// Shader storage bindings. Attribute buffers exist only where the scene has the attribute.
#define SC_SSBO_WALKS_CUT_SHORT 1  // uint: single-pass rays whose walk a loop limit ended
#define SC_SSBO_NORMALS 3         // float nx, ny, nz per vertex
#define SC_SSBO_COLORS 4          // uint RGBA8 (alpha unused) per vertex
#define SC_SSBO_PLANES 7          // float grid planes: x's n_x + 1, then y's, then z's
#define SC_SSBO_EMPTY_SPACE 8     // the traversal's map, bytes packed little-endian into uints
#define SC_SSBO_CELLS 9           // dvec4 lo, hi per cluster cell, re-based (ray passing)
#define SC_SSBO_COUNT 10          // binding points 0 .. 9 (0, 2, 5 and 6 are unused)

// Which part of its ray a cast traces (FrameBlock.cast_window.x; gpu/kernels/ray.glsl):
//  - the whole ray: one worker holds the whole scene (shardcast-render);
//  - ray passing: only the rays SC_TEXTURE_RAY_SOURCES names, each over the part of its line
//    from where it enters this cell to where it leaves it, the windows of consecutive cells
//    meeting at one float (the previous cell's exit), so that every hit is found by exactly
//    one cell;
//  - sort-last: the named rays over their whole segment in the cell, widened by the tolerance;
//    the master keeps each pixel's nearest (t, primid) over the cells.
#define SC_CAST_WHOLE_RAY 0
#define SC_CAST_RAY_PASSING 1
#define SC_CAST_SORT_LAST 2
// SC_TEXTURE_RAY_SOURCES values: not cast; cast from where it enters the scene (or, sort-last,
// cast); otherwise 1 + the cell the ray leaves into this one.
#define SC_RAY_NOT_CAST 0u
#define SC_RAY_FROM_EYE 0xFFFFu

// The multi-pass schedule (gpu/multi_pass.h). A ray's state is its pixel's depth; a stage's pass
// draws its quad at the depth of the state it leaves its rays in, with GL_LESS, so it reaches
// only rays in the states above (later states are lower) and early-z culls all others. Exact
// in float and in NDC (z = 2 d - 1), so GL_EQUAL compares exactly.
#define SC_DEPTH_CREATING 1.0      // the clear value: no ray yet
#define SC_DEPTH_TRAVERSING 0.75   // walking the grid
#define SC_DEPTH_INTERSECTING 0.625  // at a non-empty cell (inside a traverse pass, see there)
#define SC_DEPTH_INTERSECTED 0.5   // the walk is over with a hit
#define SC_DEPTH_SHADED 0.25       // primid, Z and RGB written
#define SC_DEPTH_OUT 0.125         // no hit: missed the scene, the cell or every triangle

// Multi-pass uniforms (explicit locations) and the texture units of the walk state.
#define SC_UNIFORM_QUAD_DEPTH 0    // float: the window depth of the full-screen quad
#define SC_UNIFORM_STEPS 1         // int: cells a traverse pass visits at most
#define SC_UNIFORM_ADVANCE_HITS 2  // bool: the advance pass moves finished hits (else misses)
#define SC_UNIFORM_CAST_RECT 3     // uvec4 x0, y0, x1, y1: the compute kernel's pixels
#define SC_TEXTURE_FIRST_STATES 3  // the depth target, read by the compute kernel
#define SC_TEXTURE_WALK_CELLS 0    // RGBA32UI: the walk's state (x = SC_WALK_OVER: over), best
                                   // triangle
#define SC_TEXTURE_WALK_HITS 1     // R32F: best t
#define SC_TEXTURE_RAY_SOURCES 2   // R16UI: per pixel, SC_RAY_* (ray passing and sort-last)
#define SC_TEXTURE_COVERAGE_BOXES 6  // RGBA32F buffer texture: lo, hi per proxy box, re-based
// Image units (imageLoad of buffer textures, read-only).
#define SC_IMAGE_POSITIONS 0       // RGBA32F: x, y, z per vertex, re-based; w 0
#define SC_IMAGE_CELL_TRIANGLES 1  // RGBA32UI per entry of the grid's CSR lists (of the
                                   // hierarchy's leaves, for bvh): the triangle's corners a, b, c
                                   // (canonical order) and id
#define SC_IMAGE_CELL_OFFSETS 2    // R32UI: cells + 1 (the grid's CSR offsets)
#define SC_IMAGE_CELL_SPLITS 3     // R32UI per cell: how its list is split (SC_SPLIT_*)
#define SC_IMAGE_BVH_NODES 4       // RGBA32UI: two texels a node of the hierarchy (scene/bvh_layout.h)
#define SC_IMAGE_BVH_PARENTS 5     // R32UI: a sibling pair's parent
// The compute kernel's outputs, the frame's targets as images.
#define SC_IMAGE_OUT_PRIMID 6      // R32UI
#define SC_IMAGE_OUT_Z 7           // R32F
#define SC_IMAGE_OUT_COLOR 8       // RGBA32F
#define SC_IMAGE_OUT_T 9           // R32F
#define SC_IMAGE_COUNT 10
// A cell's list split at the cell's midplane on one axis: its entries ordered as those wholly
// below the midplane, those that reach both halves, those wholly above. Bits 0-1: the axis, or
// SC_SPLIT_NONE; bits 2-16: the entries below; bits 17-31: the entries in both halves.
#define SC_SPLIT_NONE 3u
#define SC_SPLIT_COUNT_BITS 15u
#define SC_SPLIT_WORD(axis, below, both) \
  ((axis) | ((below) << 2u) | ((both) << (2u + SC_SPLIT_COUNT_BITS)))
#define SC_SPLIT_AXIS(word) ((word) & 3u)
#define SC_SPLIT_BELOW(word) (((word) >> 2u) & ((1u << SC_SPLIT_COUNT_BITS) - 1u))
#define SC_SPLIT_BOTH(word) ((word) >> (2u + SC_SPLIT_COUNT_BITS))
#define SC_WALK_OVER 0xFFFFFFFFu
#define SC_NO_TRIANGLE 0xFFFFFFFFu

// Per frame. Doubles carry what must not be rounded before the ray is formed: the camera and the
// boxes the ray is clipped against (scene/camera.h is float64 on the wire).
SC_UNIFORM_BLOCK_BEGIN(FrameBlock, SC_UBO_FRAME)
  dvec4 eye;       // xyz: the eye minus the re-basing origin
  dvec4 forward;   // xyz: f of the conventions
  dvec4 right;     // xyz: r
  dvec4 up;        // xyz: u
  dvec4 scene_lo;  // xyz: the whole scene's box, re-based (rays are clipped to it first)
  dvec4 scene_hi;
  dvec4 cell_lo;   // xyz: this worker's cell, re-based
  dvec4 cell_hi;
  dvec4 screen;    // s = tan(fov_y / 2), aspect = width / height, width, height
  vec4 grid_lo;    // xyz: the grid's box in float (= its first planes); w: hit tolerance
  vec4 grid_hi;    // xyz: the grid's last planes
  vec4 cells_per_unit;   // xyz: resolution / extent (0 on a flat axis), for first guesses only
  ivec4 grid_resolution; // xyz: cells per axis; w: the most steps a walk can take
  ivec4 plane_offset;    // xyz: where each axis's planes start in SC_SSBO_PLANES
  ivec4 cast_window;     // x: SC_CAST_*; y: this worker's cell; z: cells in SC_SSBO_CELLS
SC_UNIFORM_BLOCK_END(FrameBlock, frame)

#ifdef __cplusplus
// std140: a dvec4 is 32 bytes aligned to 32, a vec4/ivec4 16 aligned to 16.
static_assert(sizeof(dvec4) == 32 && sizeof(vec4) == 16 && sizeof(ivec4) == 16);
static_assert(offsetof(FrameBlock, eye) == 0);
static_assert(offsetof(FrameBlock, screen) == 256);
static_assert(offsetof(FrameBlock, grid_lo) == 288);
static_assert(offsetof(FrameBlock, cells_per_unit) == 320);
static_assert(offsetof(FrameBlock, grid_resolution) == 336);
static_assert(offsetof(FrameBlock, plane_offset) == 352);
static_assert(offsetof(FrameBlock, cast_window) == 368);
static_assert(sizeof(FrameBlock) == 384);
}  // namespace shardcast::gpu::layout
#endif
