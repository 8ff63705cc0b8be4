# The ci profile (tests/regression) runs in portable numerics, so its baseline compares exactly on any x86-64 CPU.
numerics: portable
