"""Handle detectors behind one interface (:class:`HandleDetector`).

``prior`` projects the mapped handle; the learned ones (``torch_detector``, ``onnx_yolo``,
``darknet``) are imported from their own modules so that importing this package stays light.
"""

from .base import DOORDETECT_CLASSES, Detection, HandleDetector, widen_box
from .prior import PriorHandleDetector, handle_geometry_points_H

__all__ = ["DOORDETECT_CLASSES", "Detection", "HandleDetector", "widen_box", "PriorHandleDetector",
           "handle_geometry_points_H"]
