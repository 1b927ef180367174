"""Fast BIM views by raycasting (open3d): depth, normals, element id, edges; no GPU needed."""
