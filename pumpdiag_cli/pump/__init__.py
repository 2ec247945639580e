"""The pump: the mechanism model g(x, θ) (:mod:`.model`, SPEC §1) and the fault catalogue and
ramps (:mod:`.faults`, SPEC §2)."""
