// The bvh traversal (SC_TRAVERSAL_BVH): the hierarchy of scene/bvh_layout.h, walked nearest child
// first and culled by the best hit so far, in place of the grid walk (walk.glsl). It offers what
// the casts ask of a walk: walk_setup, walk_start, walk_state, walk_resume and cast_walk.
//
// No stack: per-lane indexed arrays run lane by lane on llvmpipe. The walk's state is the node
// it stands on and a trail of one bit a level below the root, set where the far child is still
// to be visited (Afra & Szirmay-Kalos 2014): going back up follows the parents. That state is
// three words, so a multi-pass frame keeps it in the walk-state target as the grid walks keep
// their cell, and a resumed walk takes the steps the single-pass one takes.
//
// One copy of a pair's loads and box tests in the loop: going back up to a far child through
// the parents stands on its parent with that child alone eligible, and the next step tests the
// pair again. llvmpipe runs the whole loop body for every lane of a block, with `if`s as masks,
// so a second copy (the far child's box loaded and tested where it is found) cost more than the
// one box test it saves: one copy takes 0.82-0.90x the frame of two at 1024², 0.86-0.87x at
// 512².
//
// Exactness. The walk visits every leaf whose box the ray meets within its window and not past
// the best hit's t (a tie on t included: the total order of keep_nearest still decides), and
// each leaf's triangles go through intersect_cell, the grids' test. A box holds its triangles
// widened by a margin of its own magnitude (scene/bvh_layout.h), far more than the float ray's
// and the box test's rounding, so it is never culled while a triangle in it could still be kept:
// the walk ends with the nearest acceptable hit of the window, which is what the grid walks end
// with.
// Culling is only a question of speed, so the box test needs no `precise`.

layout(binding = SC_IMAGE_BVH_NODES, rgba32ui) readonly uniform uimageBuffer bvh_nodes;
layout(binding = SC_IMAGE_BVH_PARENTS, r32ui) readonly uniform uimageBuffer bvh_parents;

// A unit direction component below this moves the ray less than 1e-10 over 1e8 units: such an
// axis is tested by position, never divided by (as the grid walk's kMovingEpsilon).
const float kBvhMovingEpsilon = 8.673617e-19;  // 2^-60

vec3 bvh_origin;
vec3 bvh_inverse_direction;
bvec3 bvh_moving;
float bvh_t_min;
float bvh_t_max;
// The node the walk stands on (its box is met, its children not yet tested), as a position of
// scene/bvh_layout.h, with what its texels say of it: its children's pair or its first triangle,
// and 0 or its triangle count.
uint bvh_node;
uint bvh_ref;
uint bvh_count;
// Which children of the pair may be entered (bit 0 the pair's first, bit 1 its second): both,
// but where the walk went back up to a pending far child and tests its pair again for it alone.
uint bvh_eligible;
uvec2 bvh_trail;  // bit i (x holds bits 0-31): the far child at i levels up is still to come
// The far children of the trail's lowest set bits, the nearest first (x), as a short stack in
// registers (Laine's short stack over the restart trail): each one's position, its texels' ref
// and count, and where the ray enters its box. A far child taken from it needs no load: not its
// parents' to go up, nor its box to test again (its entry t, checked against the best hit, is
// the test). Full, it drops its deepest entry, whose bit the trail keeps: the walk finds that
// one through the parents, as it finds every far child of a resumed walk (the stack is empty).
const int kBvhStackSize = 4;
uvec4 bvh_stack_node;
uvec4 bvh_stack_ref;
uvec4 bvh_stack_count;
vec4 bvh_stack_t;
int bvh_stack_size;

struct BvhNode {
  vec3 lo;
  vec3 hi;
  uint ref;
  uint count;
};

BvhNode bvh_load(uint position) {
  uvec4 lo = imageLoad(bvh_nodes, int(2u * position));
  uvec4 hi = imageLoad(bvh_nodes, int(2u * position + 1u));
  return BvhNode(uintBitsToFloat(lo.xyz), uintBitsToFloat(hi.xyz), lo.w, hi.w);
}

// Where the ray enters node's box within its window; false where it misses the box there or
// enters it past `best_t`.
bool bvh_meets(BvhNode node, float best_t, out float t_enter) {
  float enter = bvh_t_min;
  float exit = bvh_t_max;
  bool beside = false;  // off the box on an axis the ray does not move along
  for (int k = 0; k < 3; ++k) {
    float a = (node.lo[k] - bvh_origin[k]) * bvh_inverse_direction[k];
    float b = (node.hi[k] - bvh_origin[k]) * bvh_inverse_direction[k];
    enter = bvh_moving[k] ? max(enter, min(a, b)) : enter;
    exit = bvh_moving[k] ? min(exit, max(a, b)) : exit;
    beside =
        beside || (!bvh_moving[k] && (bvh_origin[k] < node.lo[k] || bvh_origin[k] > node.hi[k]));
  }
  t_enter = enter;
  return !beside && enter <= exit && enter <= best_t;
}

void bvh_stand_on(uint position, BvhNode node) {
  bvh_node = position;
  bvh_ref = node.ref;
  bvh_count = node.count;
  bvh_eligible = 3u;
}

void bvh_push(uint far_pending) {
  bvh_trail = uvec2((bvh_trail.x << 1u) | far_pending, (bvh_trail.y << 1u) | (bvh_trail.x >> 31u));
}

// Pushes the far child at `position` (its box met at `t_enter`) with its trail bit.
void bvh_push_far(uint position, BvhNode node, float t_enter) {
  bvh_push(1u);
  bvh_stack_node = uvec4(position, bvh_stack_node.xyz);
  bvh_stack_ref = uvec4(node.ref, bvh_stack_ref.xyz);
  bvh_stack_count = uvec4(node.count, bvh_stack_count.xyz);
  bvh_stack_t = vec4(t_enter, bvh_stack_t.xyz);
  bvh_stack_size = min(bvh_stack_size + 1, kBvhStackSize);
}

// Sets up the walk of a ray; false if it misses the root's box within its window. Depends on
// the ray alone, so a multi-pass kernel repeats it to resume a walk.
bool walk_setup(vec3 origin, vec3 direction, float t_min, float t_max) {
  bvh_origin = origin;
  bvh_t_min = t_min;
  bvh_t_max = t_max;
  for (int k = 0; k < 3; ++k) {
    bvh_moving[k] = abs(direction[k]) >= kBvhMovingEpsilon;
    bvh_inverse_direction[k] = bvh_moving[k] ? 1.0 / direction[k] : 0.0;
  }
  BvhNode root = bvh_load(0u);
  bvh_stand_on(0u, root);
  float t_enter;
  return bvh_meets(root, infinity(), t_enter);
}

bool walk_start(vec3 origin, vec3 direction, float t_min, float t_max) {
  bvh_trail = uvec2(0u);
  bvh_stack_size = 0;
  return walk_setup(origin, direction, t_min, t_max);
}

// The walk's state for the multi-pass targets: the position (below 2^30) and, above it, the
// children not eligible (never SC_WALK_OVER in x, for some child always is).
uvec3 walk_state() { return uvec3(bvh_node | ((3u - bvh_eligible) << 30u), bvh_trail); }

// After walk_setup: continues a walk from its state.
void walk_resume(uvec3 state) {
  uint position = state.x & 0x3FFFFFFFu;
  bvh_stand_on(position, bvh_load(position));
  bvh_eligible = 3u - (state.x >> 30u);
  bvh_trail = state.yz;
  bvh_stack_size = 0;
}

// Goes back up to the nearest far child still to come: stands on it where the short stack has
// it and the ray meets its box within `best_t`, else on its parent with it alone eligible (the
// next step tests its box); false when none is left.
bool bvh_next_pending(float best_t) {
  // From the short stack: its top is the trail's lowest set bit.
  while (bvh_stack_size > 0) {
    // Up to the level of the trail's lowest set bit: the trail shifted right by its index.
    uint levels =
        bvh_trail.x != 0u ? uint(findLSB(bvh_trail.x)) : 32u + uint(findLSB(bvh_trail.y));
    bvh_trail = levels >= 32u ? uvec2(bvh_trail.y >> (levels - 32u), 0u)
                : levels == 0u
                    ? bvh_trail
                    : uvec2((bvh_trail.x >> levels) | (bvh_trail.y << (32u - levels)),
                            bvh_trail.y >> levels);
    bvh_trail.x &= ~1u;
    // The walk stands at the far child's level, entered or passed by: going on up starts there.
    bvh_node = bvh_stack_node.x;
    bvh_ref = bvh_stack_ref.x;
    bvh_count = bvh_stack_count.x;
    float t_enter = bvh_stack_t.x;
    bvh_stack_node = bvh_stack_node.yzwx;
    bvh_stack_ref = bvh_stack_ref.yzwx;
    bvh_stack_count = bvh_stack_count.yzwx;
    bvh_stack_t = bvh_stack_t.yzwx;
    --bvh_stack_size;
    bvh_eligible = 3u;
    // What the box test would say again: the ray met the box there, and the best hit may since
    // have come nearer.
    if (t_enter <= best_t) return true;
  }
  // Up through the parents to the level of the trail's lowest set bit, and one more, to the
  // parent of that far child: its pair is tested again with the far child alone eligible, by
  // bvh_reach_leaf's one copy of a pair's test (on llvmpipe a second copy of the loads and box
  // tests in the loop cost more than the test of the nearer child it saves).
  while ((bvh_trail.x & 1u) == 0u) {
    if (bvh_trail == uvec2(0u)) return false;
    bvh_trail = uvec2((bvh_trail.x >> 1u) | (bvh_trail.y << 31u), bvh_trail.y >> 1u);
    bvh_node = imageLoad(bvh_parents, int(bvh_node >> 1u)).x;
  }
  if ((bvh_trail.x & 1u) == 0u) {
    walk_cut_short = true;  // reached only through llvmpipe's loop count (intersect.glsl)
    return false;
  }
  uint far = bvh_node ^ 1u;
  bvh_trail = uvec2((bvh_trail.x >> 1u) | (bvh_trail.y << 31u), bvh_trail.y >> 1u);
  bvh_node = imageLoad(bvh_parents, int(far >> 1u)).x;
  bvh_ref = far >> 1u;
  bvh_count = 0u;
  bvh_eligible = 1u << (far & 1u);
  return true;
}

const int kBvhLeaf = 0;    // the walk stands on a leaf
const int kBvhOver = 1;    // the walk is over
const int kBvhPaused = 2;  // the budget ran out between nodes

// Takes the walk's steps down the tree, each one of `budget`, until it stands on a leaf: both
// children's boxes (one pair, four texels) are tested, the nearer met eligible one is entered
// and the other, if met and eligible, left to the trail. Its own loop, apart from the triangle loop, as the grid
// walks' empty cells (walk.glsl).
int bvh_reach_leaf(inout int budget, float best_t) {
  for (; budget > 0; --budget) {
    if (bvh_count != 0u) return kBvhLeaf;
    uint first = 2u * bvh_ref;
    BvhNode a = bvh_load(first);
    BvhNode b = bvh_load(first + 1u);
    SC_COUNT(x, 2u);
    float t_a, t_b;
    bool meets_a = bvh_meets(a, best_t, t_a) && (bvh_eligible & 1u) != 0u;
    bool meets_b = bvh_meets(b, best_t, t_b) && (bvh_eligible & 2u) != 0u;
    if (meets_a && meets_b) {
      if (t_b < t_a) {
        bvh_push_far(first, a, t_a);
        bvh_stand_on(first + 1u, b);
      } else {
        bvh_push_far(first + 1u, b, t_b);
        bvh_stand_on(first, a);
      }
    } else if (meets_a || meets_b) {
      bvh_push(0u);
      if (meets_a) {
        bvh_stand_on(first, a);
      } else {
        bvh_stand_on(first + 1u, b);
      }
    } else if (!bvh_next_pending(best_t)) {
      return kBvhOver;
    }
  }
  return kBvhPaused;
}

// Casts on for at most `budget` steps (a step: one node's children tested, or one leaf's
// triangles); true when the cast is over (else it paused, its state kept for walk_resume).
bool cast_walk(CastRay ray_cast, int budget, inout Hit best) {
  while (budget > 0) {
    int reached = bvh_reach_leaf(budget, best.t);
    if (reached != kBvhLeaf) return reached == kBvhOver;
    --budget;
    SC_COUNT(y, 1u);
    intersect_cell(ray_cast.ray, ray_cast.sheared, bvh_ref, bvh_ref + bvh_count, best);
    if (!bvh_next_pending(best.t)) return true;
  }
  return false;
}
