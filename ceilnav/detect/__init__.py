"""Cross marker detection: ``detect_crosses(image, config, camera) -> Detections``."""

from ceilnav.detect.config import DetectorConfig
from ceilnav.detect.detector import Detections, detect_crosses

__all__ = ["DetectorConfig", "Detections", "detect_crosses"]
