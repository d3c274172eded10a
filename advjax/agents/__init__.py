"""The learners: SAC (losses, updates, act), its networks, and the replay (flat n-step ring, HER episodes)."""
