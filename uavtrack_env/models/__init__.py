"""The physics: pure batched functions, no PettingZoo, SB3 or policies here."""
