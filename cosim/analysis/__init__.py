"""What a run means: summary metrics, the paper's figures, the stability check."""
