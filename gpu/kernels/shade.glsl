// Shading of shared/conventions.md: one head light at the eye, Phong with l = h = v.

vec3 shade_hit(Hit hit, vec3 weights, vec3 direction) {
  uvec3 corners = triangle_corners(hit.triangle);
  vec3 normal = vec3(0.0);
#ifdef SC_HAS_NORMALS
  normal = weights.x * vec3(normals[3u * corners.x], normals[3u * corners.x + 1u],
                                normals[3u * corners.x + 2u]) +
           weights.y * vec3(normals[3u * corners.y], normals[3u * corners.y + 1u],
                                normals[3u * corners.y + 2u]) +
           weights.z * vec3(normals[3u * corners.z], normals[3u * corners.z + 1u],
                                normals[3u * corners.z + 2u]);
#endif
  float length_of_normal = length(normal);
  if (!(length_of_normal > 0.0)) {
    // No normals, or opposite ones that cancel here: the face normal (its sign does not
    // matter, n is turned to face the viewer).
    vec3 a = vertex_position(corners.x);
    normal = cross(vertex_position(corners.y) - a, vertex_position(corners.z) - a);
    length_of_normal = length(normal);
  }
  // A sliver that float rounding flattened keeps n = 0 (ambient only), never a NaN.
  normal = length_of_normal > 0.0 ? normal / length_of_normal : vec3(0.0);

  vec3 albedo = vec3(0.8);
#ifdef SC_HAS_COLORS
  albedo = weights.x * unpackUnorm4x8(colors[corners.x]).rgb +
           weights.y * unpackUnorm4x8(colors[corners.y]).rgb +
           weights.z * unpackUnorm4x8(colors[corners.z]).rgb;
#endif
  // Turning n to face the viewer makes dot(n, v) its absolute value.
  float n_dot_v = abs(dot(normal, -direction));
  vec3 color = albedo * (0.1 + 0.7 * n_dot_v) + 0.2 * pow(n_dot_v, 32.0);
  return clamp(color, 0.0, 1.0);
}
