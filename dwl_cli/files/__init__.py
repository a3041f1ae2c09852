"""Files a user gives and files dwl writes: file-system plumbing, track/profile/robot loaders, teleop logs, advice files, shard files."""
