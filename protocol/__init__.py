"""The contract between eaog's processes: messages, key expressions, codec and schemas."""
