"""The handle box: choosing among the detector's boxes, and the depth proposals without a map."""
