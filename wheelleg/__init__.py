"""The ``wheelleg`` command (the top floor): it joins evaluation, training and deployment, which sit below it."""
