"""The pure control cycle: frames in, frames and records out (controller, estimator, frame clock, servo, lifecycle,
energy accounting and their compiled kernels); no I/O, no threads, nothing of the service shell."""
