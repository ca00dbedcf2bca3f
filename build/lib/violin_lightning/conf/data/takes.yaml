# Recorded takes on disk (see README, "Take format"). Nothing is synthesised.
defaults:
  - synthetic
data_dir: ???
synthesize: null
