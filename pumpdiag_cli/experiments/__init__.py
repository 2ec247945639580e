"""Experiments built from the core: scenarios and their simulation (:mod:`.simulate`), the
diagnosis pipeline (:mod:`.pipeline`), calibration from a healthy recording
(:mod:`.calibration`), the method comparison (:mod:`.comparison`), and the bounds on what a
run may ask for (:mod:`.limits`)."""
