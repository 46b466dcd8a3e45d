"""The ground map for the unmarked-ground landing (issue 28): classifier votes and depth heights
fused over every frame in a metric grid of the autopilot's local frame (``touchdownd.groundmap.grid``)."""
