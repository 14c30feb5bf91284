"""The scenario corpus, packaged so `dvnfc simulate` finds it from any directory."""
