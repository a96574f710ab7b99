"""Sec. 4: deformation transfer onto M_R, binding, the target moved by V_C.

* :mod:`.binding`: binding of target vertices to the registered reference mesh
  (paper Sec. 4.2); ``Binding``, ``CorrespondenceTests``, ``bind``,
  ``correspondence_tests``, ``medial_radius``.
* :mod:`.retarget`: deformation transfer: retarget a source animation onto the
  registered reference mesh; ``DeformationTransfer``, ``retarget``,
  ``naive_transfer``, ``triangle_frames``.
* :mod:`.target`: animation transfer onto the target mesh (paper Sec. 4.2, per
  frame); ``TargetTransfer``, ``TransferResult``, ``TransferSetUp``,
  ``transfer_animation``, ``write_like``.
"""
