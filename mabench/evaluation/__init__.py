"""Evaluation: the episode runner, statistics and leaderboards."""
