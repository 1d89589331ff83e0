"""``python -m crowdrl.pretrained``: list (or ``--export``) the shipped policies."""

from crowdrl.pretrained import main

main()
