# Light profile (`--env quick`): the same grid with fewer epochs, for a laptop-class CPU.
train:
  epochs: 2000
