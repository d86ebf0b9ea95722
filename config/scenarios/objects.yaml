# The object set: foam block, cup, rubber toy, pouch, each at Table I case A.
scenarios: [object_foam_block.yaml, object_cup.yaml, object_rubber_toy.yaml,
            object_pouch.yaml]
