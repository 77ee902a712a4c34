"""The paper's study (``twsbr bench paper``), the sweeps beyond it, and the minimum-time bound."""
