"""Diagnosis from the bank's innovations: multi-model probabilities, fusion and assessment
(:mod:`.probability`, Eq. 4–5, 12–13) with their compiled recursion, the SVM posterior
(:mod:`.svm`, Eq. 6–11), change detectors (:mod:`.detectors`), verdicts (:mod:`.verdict`) and
metrics (:mod:`.metrics`, Eq. 22–23)."""
