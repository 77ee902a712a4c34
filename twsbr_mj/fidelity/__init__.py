"""The analytic model against MuJoCo: ``twsbr validate``, its checks, the contact-free twin, probes."""
