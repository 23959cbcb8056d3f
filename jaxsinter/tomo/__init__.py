"""Tomography coupling: 3-D grey-level images <-> particles, tracks and the mean-field analysis.

Conventions (every module of this package):

- a volume (stack) is a numpy array indexed ``[z, y, x]``; the origin of the Cartesian frame is
  the corner of voxel (0, 0, 0), so the centre of voxel ``[k, j, i]`` lies at
  ``((i + 1/2) v, (j + 1/2) v, (k + 1/2) v)`` for the voxel edge ``v``;
- positions and sizes in tables are µm (``*_um`` names), as in the particle CSV that
  :func:`jaxsinter.packing.generate.read_particle_csv` reads (header ``x,y,z,r``); DEM objects stay SI.

Modules: :mod:`.io` (TIFF/HDF5 volumes, particle tables), :mod:`.render` (synthetic tomograms
from packings and run frames), :mod:`.segment` (threshold + distance transform + watershed),
:mod:`.track` (mean-field-predicted linking between scans), :mod:`.meanfield` (affine fit,
non-affine residual, rearrangement flags, trajectory figure, run files), :mod:`.measure`
(density and size distribution for packing generation, electrode discontinuity of a Ni image),
:mod:`.cli` (``jaxsinter tomo render|segment|track|analyse``). See docs/physics.md §8.
"""
