"""Tests of rl.critics."""
