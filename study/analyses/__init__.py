"""The analyses beside the study: the paper's tables replayed, one-step mismatch, the plant's
steady map, identification and the oracle bound."""
