"""The exact Boolean engine's stages (Jiang et al.'s pipeline, made exact): candidate pairs
(`candidates`), edge-face crossings (`crossings`), retriangulation of the crossed faces
(`retriangulate`, `triangulate`, `order`), inside/outside labels and region growing
(`classify`), the result's cleanup (`cleanup`, `cleanup_kernels`, `simplify`), half-edge
topology (`topology`), run in order by `pipeline`. The public operations are in
`millsim.boolean`; the milling loop calls `pipeline.boolean_faces` on a workpiece patch.
"""
