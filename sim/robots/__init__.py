"""The simulated robots: one module per robot plus the shared plant base."""
