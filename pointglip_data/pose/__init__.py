"""6-DoF object pose from RGB-D by a particle filter: template building, segmentation in a 2D box, coherence
criteria (distance, curvature, HSV), the vectorised filter, synthetic benchmark scenes, metrics and baselines.

Open3D (the `pose` extra) is imported lazily, only by the functions that need it.
"""
