"""The replay study: protocols of runs, their statistics, and offline screening of learner settings."""
