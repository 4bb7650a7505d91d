"""Motion data: BVH files, skeletons, the canonical body, joint maps from any rig, retargeting, corpora and the bundled sample takes."""
