"""Domain types every stage and transport shares; nothing here imports a transport or a model runtime."""
