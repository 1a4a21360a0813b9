"""Model-card templates, installed as the package data ``sg_stereo.model_cards`` (see ``sg_stereo/model_card.py``)."""
