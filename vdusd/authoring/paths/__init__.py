"""Camera-path operations across sources and shots (issue 15).

* :mod:`.transplant` — Algorithm 4.2: register a camera path tracked in a foreign frame onto a
  view space (isotropic scale from a known dimension, average character ground position A -> A',
  average camera B -> B', up axes aligned, the animator's offset and rotation on top).
* :mod:`.extend` — book 4.6.3: append a segment to a path, C1 (or C2) at the join in position,
  orientation and focal length, time codes continuing.
* :mod:`.seam` — book 3.6.3: hand over between a keyframed part of a shot and a view-dependent
  part: a camera spline C1 at both ends and a pose cross-fade over the same frames.
* :mod:`.splines` — the Hermite pieces (position, focal length, rotation in the exponential map
  about the piece's first orientation) and the one-sided end derivatives they join to.
* :mod:`.track` — cameras read into and written from camera states in a view space's frame.
* :mod:`.describe` — what ``vdusd inspect`` reports about the cameras and paths these made
  (VdProvenanceAPI method transplant / extend / seam).

Entry points: :func:`.transplant.transplant`, :func:`.extend.extend_path`, :func:`.seam.seam`.
"""
