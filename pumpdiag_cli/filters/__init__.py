"""The filters: the unscented Kalman filter of each state model (:mod:`.ukf`, SPEC §3), the
bank and its tuning (:mod:`.bank`), and the fast bank the pipeline runs (:mod:`.fastbank`) with
its compiled loop (:mod:`.bank_kernels`)."""
