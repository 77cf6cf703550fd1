"""A Personalizer-compatible Rank/Reward API on the decision service."""
