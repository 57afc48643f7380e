"""The paper's foreground: vehicle classes (Cityscapes-style names).

One place for this list. The synthetic renderer draws these classes, the detector's class map
(`pipeline.masks.label_spaces`) maps its labels onto them, and a caller may select a subset.
"""

VEHICLE_CLASSES = ("car", "truck", "van", "bus", "bicycle", "motorcycle")
