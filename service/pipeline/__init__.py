"""The stages of ``plan()`` (``service.pipeline.run``), one module each, in pipeline order:

filter (``filtering``), plane (``support_plane``), outliers (``filtering``), segment
(``normals``, ``segmentation``), describe (``objects``), classify (``shape_classes``),
relate (``relations``), sample (``completion``, ``sampling``), score (``scoring``,
``learned_quality``), decline (``decline``), order (``grasp_order``).
"""

# numba's CPU features are fixed when its first kernel is decorated: set them before any
# stage module below is imported.
from service.pipeline import kernel_target as _kernel_target  # noqa: F401
