// The coverage pass (gpu/renderer.cpp): the proxy boxes of the grid's non-empty cells, drawn
// with the conventions' camera, so that a pixel they leave uncovered starts its ray out and
// early-z culls it in every pass. A box is 12 triangles, 36 vertices with no vertex buffer:
// gl_VertexID names the box (its lo and hi texels) and the corner.
layout(binding = SC_TEXTURE_COVERAGE_BOXES) uniform samplerBuffer coverage_boxes;

// Corner c is (c & 1 ? hi.x : lo.x, c & 2 ? hi.y : lo.y, c & 4 ? hi.z : lo.z); two triangles a
// face. Coverage is the same whichever faces culling keeps: a box seen from outside projects
// to the same silhouette through its front faces as through its back ones.
const int kBoxCorners[36] = int[36](0, 2, 3, 0, 3, 1, 4, 5, 7, 4, 7, 6, 0, 1, 5, 0, 5, 4,
                                    2, 6, 7, 2, 7, 3, 0, 4, 6, 0, 6, 2, 1, 3, 7, 1, 7, 5);

void main() {
  int box = gl_VertexID / 36;
  int corner = kBoxCorners[gl_VertexID % 36];
  vec3 lo = texelFetch(coverage_boxes, 2 * box).xyz;
  vec3 hi = texelFetch(coverage_boxes, 2 * box + 1).xyz;
  vec3 p = vec3((corner & 1) != 0 ? hi.x : lo.x, (corner & 2) != 0 ? hi.y : lo.y,
                (corner & 4) != 0 ? hi.z : lo.z);
  dvec3 v = dvec3(p) - frame.eye.xyz;
  // The inverse of ray generation (gpu/kernels/ray.glsl): a point on pixel (x, y)'s ray has
  // (v.r, v.u) / v.f = ((2 (x + 0.5) / width - 1) s aspect, (1 - 2 (y + 0.5) / height) s), and
  // image row y is GL row y. z stays 0: the renderer only draws where every corner is in front
  // of the eye (w > 0), and the fragment shader writes the depth.
  double s = frame.screen.x;
  gl_Position = vec4(float(dot(v, frame.right.xyz) / (s * frame.screen.y)),
                     float(-dot(v, frame.up.xyz) / s), 0.0, float(dot(v, frame.forward.xyz)));
}
