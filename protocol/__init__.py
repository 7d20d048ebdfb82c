"""The contract every platoon process agrees on: scenario schema, messages, constants."""
