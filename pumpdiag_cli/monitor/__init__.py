"""``pumpdiag monitor``: the streaming diagnosis. The pure core (:mod:`.stream`, :mod:`.alarm`,
:mod:`.parse`) takes the fleet's state and the samples that arrived and returns the new state
and the events; the shell around it reads sources (:mod:`.sources`), keeps the history
(:mod:`.history`) and the checkpoints (:mod:`.state`)."""
