"""Prognosis (beyond the paper): the severity of an isolated fault and its rate
(:mod:`.severity`, compiled in :mod:`.severity_kernel`), and the remaining useful life and
prognostic metrics (:mod:`.rul`)."""
