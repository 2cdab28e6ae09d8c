"""flyanchor: autonomy stack for wire-driven robots with flying anchors.

Conventions (stated once, used everywhere):

* World frame: right-handed, z up, metres. Every other frame is named in the variable
  (``p_world``, ``T_world_camera`` maps camera-frame points into the world frame).
* Transforms are 4x4 homogeneous matrices ``T_<to>_<from>``.
* Quaternions use scipy's scalar-last order **(x, y, z, w)**, always through
  :class:`scipy.spatial.transform.Rotation`; no quaternion algebra is hand-written.
* Camera frames follow the optical convention: x right, y down, z forward along the view.
* SI units inside the stack (m, s, rad, N); Tello rc units (-100..100) exist only at the link.
"""

__version__ = "0.1.0"
