"""Marker systems beyond the pads' AprilTags: WhyCode (``whycode``)."""
