"""What every task runs on: the loop's clock, structured task groups and the typed bus."""
